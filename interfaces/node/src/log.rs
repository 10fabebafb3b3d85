//! Logs: every process logs through `tracing` ([`init`]), filtered by `RUST_LOG`
//! (`tracing-subscriber`'s `EnvFilter`; `info` when unset), on stderr, one line an event:
//!
//! - text (the default): `vg-graph: message key=value …`, with `warning:`, `error:`,
//!   `debug:` or `trace:` before the message for those levels — what the supervisor
//!   prefixes with `[name]`;
//! - JSON (`VG_LOG_FORMAT=json`, which `vg launch --log-format json` sets for its
//!   processes): `{"timestamp", "level", "target", "process", "message", …fields}`.
//!
//! The line a command ends with on an error (`vg_node::process::exit_with`) is not a
//! log event and stays one plain line.

use std::fmt;

use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::fmt::format::Writer;
use tracing_subscriber::fmt::time::{FormatTime, SystemTime};
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields};
use tracing_subscriber::registry::LookupSpan;

/// The environment variable that picks the format (`text` or `json`).
pub const FORMAT_ENV: &str = "VG_LOG_FORMAT";

/// How log lines are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum LogFormat {
    /// `process: message` lines.
    #[default]
    Text,
    /// One JSON object a line, with a `process` field.
    Json,
}

impl LogFormat {
    /// The format `VG_LOG_FORMAT` names (text when unset or unknown).
    pub fn from_env() -> LogFormat {
        match std::env::var(FORMAT_ENV).as_deref() {
            Ok("json") => LogFormat::Json,
            _ => LogFormat::Text,
        }
    }

    /// Its name, as `VG_LOG_FORMAT` spells it.
    pub fn name(self) -> &'static str {
        match self {
            LogFormat::Text => "text",
            LogFormat::Json => "json",
        }
    }
}

/// The format set by the first [`init`] or [`init_as`].
static FORMAT: std::sync::OnceLock<LogFormat> = std::sync::OnceLock::new();

/// The format this process logs in (what [`init`] chose; `VG_LOG_FORMAT` before it ran).
/// The supervisor passes it to the processes it starts.
pub fn format() -> LogFormat {
    FORMAT.get().copied().unwrap_or_else(LogFormat::from_env)
}

/// Sets up logging for process `process` (its binary's name) in the format
/// `VG_LOG_FORMAT` names. A second call does nothing.
pub fn init(process: &'static str) {
    init_as(process, LogFormat::from_env());
}

/// As [`init`], in `format`.
pub fn init_as(process: &'static str, format: LogFormat) {
    let format = *FORMAT.get_or_init(|| format);
    let mut filter = tracing_subscriber::EnvFilter::builder()
        .with_default_directive(tracing::level_filters::LevelFilter::INFO.into())
        .from_env_lossy();
    // Zenoh (vg-bridge) says at info what the bridge says better; its warnings stay.
    if std::env::var_os("RUST_LOG").is_none()
        && let Ok(quiet) = "zenoh=warn".parse()
    {
        filter = filter.add_directive(quiet);
    }
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .event_format(Line { process, format })
        .try_init();
}

/// The event formatter of both formats.
struct Line {
    process: &'static str,
    format: LogFormat,
}

/// An event's fields: the message apart, the rest in order.
#[derive(Default)]
struct Fields {
    message: String,
    rest: Vec<(&'static str, serde_json::Value)>,
}

impl Visit for Fields {
    fn record_debug(&mut self, field: &Field, value: &dyn fmt::Debug) {
        if field.name() == "message" {
            self.message = format!("{value:?}");
        } else {
            self.rest.push((
                field.name(),
                serde_json::Value::String(format!("{value:?}")),
            ));
        }
    }
    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.message = value.to_owned();
        } else {
            self.rest.push((field.name(), value.into()));
        }
    }
    fn record_i64(&mut self, field: &Field, value: i64) {
        self.rest.push((field.name(), value.into()));
    }
    fn record_u64(&mut self, field: &Field, value: u64) {
        self.rest.push((field.name(), value.into()));
    }
    fn record_f64(&mut self, field: &Field, value: f64) {
        self.rest.push((field.name(), value.into()));
    }
    fn record_bool(&mut self, field: &Field, value: bool) {
        self.rest.push((field.name(), value.into()));
    }
}

impl<S, N> FormatEvent<S, N> for Line
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        _ctx: &FmtContext<'_, S, N>,
        mut writer: Writer<'_>,
        event: &Event<'_>,
    ) -> fmt::Result {
        let mut fields = Fields::default();
        event.record(&mut fields);
        let level = *event.metadata().level();
        match self.format {
            LogFormat::Text => {
                write!(writer, "{}: ", self.process)?;
                match level {
                    Level::INFO => {}
                    Level::WARN => write!(writer, "warning: ")?,
                    Level::ERROR => write!(writer, "error: ")?,
                    Level::DEBUG => write!(writer, "debug: ")?,
                    Level::TRACE => write!(writer, "trace: ")?,
                }
                write!(writer, "{}", fields.message)?;
                for (k, v) in &fields.rest {
                    match v {
                        serde_json::Value::String(s) => write!(writer, " {k}={s}")?,
                        v => write!(writer, " {k}={v}")?,
                    }
                }
                writeln!(writer)
            }
            LogFormat::Json => {
                let mut timestamp = String::new();
                SystemTime.format_time(&mut Writer::new(&mut timestamp))?;
                let mut o = serde_json::Map::new();
                o.insert("timestamp".into(), timestamp.into());
                o.insert("level".into(), level.as_str().into());
                o.insert("target".into(), event.metadata().target().into());
                o.insert("process".into(), self.process.into());
                o.insert("message".into(), fields.message.into());
                for (k, v) in fields.rest {
                    o.insert(k.into(), v);
                }
                writeln!(writer, "{}", serde_json::Value::Object(o))
            }
        }
    }
}

/// A line another process wrote, as the supervisor passes it on in `format`: in text,
/// `[name] line`; in JSON, the line itself when it is a JSON object (a `process` field
/// added if it has none), else the line wrapped as one (`level` INFO, `message` the
/// line) — so that every line of `vg launch --log-format json` is an object.
pub fn relay(format: LogFormat, name: &str, line: &str) -> String {
    match format {
        LogFormat::Text => format!("[{name}] {line}"),
        LogFormat::Json => {
            if let Ok(serde_json::Value::Object(mut o)) =
                serde_json::from_str::<serde_json::Value>(line)
            {
                o.entry("process").or_insert_with(|| name.into());
                return serde_json::Value::Object(o).to_string();
            }
            serde_json::json!({"level": "INFO", "process": name, "message": line}).to_string()
        }
    }
}

/// A line of the supervisor's own (`[launch] restarting graph in 0.5 s`) as it prints it
/// in the format it logs in: as is in text, a JSON object (`process` `vg`) in JSON.
pub fn supervisor_line(line: &str) -> String {
    match format() {
        LogFormat::Text => line.to_owned(),
        LogFormat::Json => {
            if line.starts_with('{') && serde_json::from_str::<serde_json::Value>(line).is_ok() {
                line.to_owned()
            } else {
                relay(LogFormat::Json, "vg", line)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relayed_lines_are_prefixed_in_text_and_objects_in_json() {
        assert_eq!(
            relay(LogFormat::Text, "graph", "vg-graph: hi"),
            "[graph] vg-graph: hi"
        );
        let wrapped: serde_json::Value =
            serde_json::from_str(&relay(LogFormat::Json, "graph", "thread panicked"))
                .expect("JSON");
        assert_eq!(wrapped["process"], "graph");
        assert_eq!(wrapped["message"], "thread panicked");
        let kept: serde_json::Value = serde_json::from_str(&relay(
            LogFormat::Json,
            "graph",
            r#"{"process":"vg-graph","message":"node 3 added"}"#,
        ))
        .expect("JSON");
        assert_eq!(kept["process"], "vg-graph");
    }
}
