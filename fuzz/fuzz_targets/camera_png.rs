#![no_main]
vg_fuzz::target!(Png);
