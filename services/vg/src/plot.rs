//! PNG plots. The font is compiled in (DejaVu Sans), so text renders on any machine.

use std::path::Path;
use std::sync::Once;

use plotters::style::FontStyle;

/// The font family every plot uses.
pub const FONT: &str = "sans-serif";

/// Registers the embedded font with plotters (once per process).
pub fn init_fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The font bytes are compiled in and known to parse; a failure here would be a
        // build defect, and plots then simply lack text.
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
        let _ = plotters::style::register_font(FONT, FontStyle::Bold, dejavu::sans::bold());
    });
}

/// An error writing a plot: the path, and why.
pub fn plot_error(png: &Path, e: impl std::fmt::Display) -> anyhow::Error {
    crate::error::input(format!("{}: cannot write PNG: {e}", png.display()))
}

/// Checks that the PNG's folder exists, so that a wrong path is one clear line before
/// any work is done.
pub fn check_png_path(png: &Path) -> anyhow::Result<()> {
    let dir = png
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    if !dir.is_dir() {
        return Err(crate::error::input(format!(
            "{}: folder {} does not exist",
            png.display(),
            dir.display()
        )));
    }
    Ok(())
}
