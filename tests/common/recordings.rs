//! Rewriting recordings for the tests of incomplete and foreign files.

use grainflow_analyzer::record;
use std::path::Path;

/// Rewrites the recording `src` into `dst` keeping the messages `keep`
/// accepts (by topic and position among that topic's messages), the run
/// metadata first and the end metadata last, as the recorder writes them.
pub fn filtered(src: &Path, dst: &Path, keep: impl Fn(&str, usize) -> bool) {
    let bytes = std::fs::read(src).unwrap();
    let mut w =
        mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(dst).unwrap())).unwrap();
    let mut metadata = Vec::new();
    for r in mcap::read::LinearReader::new(&bytes).unwrap() {
        if let mcap::records::Record::Metadata(m) = r.unwrap() {
            metadata.push(m);
        }
    }
    let (end, run): (Vec<_>, Vec<_>) = metadata
        .into_iter()
        .partition(|m| m.name == record::META_END);
    for m in &run {
        w.write_metadata(m).unwrap();
    }
    let mut seen: std::collections::HashMap<String, usize> = Default::default();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let n = seen.entry(m.channel.topic.clone()).or_default();
        let k = *n;
        *n += 1;
        if keep(&m.channel.topic, k) {
            w.write(&m).unwrap();
        }
    }
    for m in &end {
        w.write_metadata(m).unwrap();
    }
    w.finish().unwrap();
}
