//! The processes' log on stderr, one setup for the simulator, the analyzer
//! and the launcher: `tracing` events filtered by `RUST_LOG` (default
//! `info`), each written as its message alone (no time, level, target or
//! span), so that a user reads plain lines, and the launcher's copies of its
//! children's logs read the same.

/// Installs the subscriber. A second call (the launcher embedding both
/// command lines, a test), or a subscriber an embedding program installed,
/// changes nothing.
pub fn init() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(false)
        .event_format(MessageOnly)
        .try_init();
}

/// The event format of [`init`]: the event's fields (its message first) and
/// a newline.
struct MessageOnly;

impl<S, N> tracing_subscriber::fmt::FormatEvent<S, N> for MessageOnly
where
    S: tracing::Subscriber + for<'a> tracing_subscriber::registry::LookupSpan<'a>,
    N: for<'a> tracing_subscriber::fmt::FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        ctx: &tracing_subscriber::fmt::FmtContext<'_, S, N>,
        mut writer: tracing_subscriber::fmt::format::Writer<'_>,
        event: &tracing::Event<'_>,
    ) -> std::fmt::Result {
        ctx.field_format().format_fields(writer.by_ref(), event)?;
        writeln!(writer)
    }
}
