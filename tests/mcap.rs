//! MCAP recording and replay (issue 5): round trip bit for bit, truncated
//! files, bad files, a third-party Python reader, the summary's indexes
//! read by mcap's seeking reader, and throughput figures
//! (printed, not asserted: run with `--nocapture` to see them). Regression
//! tests: an existing file is never replaced, a write error keeps its cause,
//! incomplete frames are reported, a foreign MCAP file is not taken for a
//! grainflow recording.

mod common;

use common::recordings::filtered;
use grainflow_analyzer::record::{self, McapRecorder, RecordOptions, ReplaySource};
use grainflow_analyzer::source::{Consumer, End, Flow, Frame, FrameSource, RunInfo, SourceStats};
use grainflow_schemas::records::{self, run_id_bytes};
use grainflow_schemas::{ContactRecord, FrameHeader, GrainRecord, ThermoRecord, SCHEMA_VERSION};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// A deterministic xorshift generator.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn f(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
    fn v(&mut self) -> [f64; 3] {
        [self.f(), self.f(), self.f()]
    }
}

/// One owned frame.
type OwnedFrame = (FrameHeader, Vec<GrainRecord>, Vec<ContactRecord>);

/// What a stream holds, owned.
#[derive(Clone, Debug, Default, PartialEq)]
struct Stream {
    /// Frames, and thermo records (in delivery order) as `Err`.
    items: Vec<Result<OwnedFrame, ThermoRecord>>,
}

impl Stream {
    fn frames(&self) -> impl Iterator<Item = &OwnedFrame> {
        self.items.iter().filter_map(|i| i.as_ref().ok())
    }
    /// Bitwise equality (`PartialEq` on floats would accept 0.0 for -0.0).
    fn bytes(&self) -> Vec<u8> {
        let mut b = Vec::new();
        for i in &self.items {
            match i {
                Ok((h, g, c)) => {
                    b.push(0);
                    b.extend_from_slice(bytemuck::bytes_of(h));
                    b.extend_from_slice(bytemuck::cast_slice(g));
                    b.extend_from_slice(bytemuck::cast_slice(c));
                }
                Err(t) => {
                    b.push(1);
                    b.extend_from_slice(bytemuck::bytes_of(t));
                }
            }
        }
        b
    }
}

/// A synthetic run: `frames` frames of `grains` grains and about twice as
/// many contacts, a thermo record before every frame.
fn synthetic(frames: u64, grains: usize, seed: u64) -> Stream {
    let mut r = Rng(seed | 1);
    let mut s = Stream::default();
    for k in 0..frames {
        let step = 100 * k;
        let dt = 1e-3;
        let time = step as f64 * dt;
        let contacts = grains * 2 + (k as usize % 3);
        let g: Vec<GrainRecord> = (0..grains)
            .map(|i| GrainRecord {
                id: i as u32,
                kind: (i % 3) as u32,
                radius: 0.5 + 0.1 * r.f(),
                mass: 0.52,
                position: r.v(),
                velocity: r.v(),
                angular_velocity: [-0.0, r.f(), r.f()],
            })
            .collect();
        let c: Vec<ContactRecord> = (0..contacts)
            .map(|i| ContactRecord {
                i: i as u32,
                j: (i as u32 + 1) % grains.max(1) as u32,
                flags: (i % 2) as u32,
                reserved: 0,
                force: r.v(),
                branch_i: r.v(),
                branch_j: r.v(),
                overlap: r.f().abs() * 1e-3,
                dissipation: r.f(),
                dissipation_dashpot: r.f(),
                dissipation_slip: r.f(),
                dissipation_stiffness: f64::from_bits(r.next() | 0x7ff8_0000_0000_0000),
            })
            .collect();
        let h = FrameHeader {
            schema_version: SCHEMA_VERSION,
            dim: 3,
            message: records::message::FRAME,
            end_reason: 0,
            run_id: run_id_bytes("mcap-test"),
            frame_index: k + u64::from(k >= 3), // one gap
            step,
            time,
            dt,
            box_lengths: [10.0, 12.0, 8.0],
            bottom_displacement: [-0.0, 0.0, 0.0],
            top_displacement: [time * 0.1, 0.0, 0.0],
            bottom_velocity: [0.0; 3],
            top_velocity: [0.1, -0.0, 0.0],
            bottom_force: r.v(),
            top_force: r.v(),
            plate_gap: 11.0 + r.f(),
            pressure: 1e-3,
            gravity: [0.0; 3],
            grain_count: grains as u64,
            contact_count: contacts as u64,
            checksum: r.next(),
        };
        let t = ThermoRecord {
            schema_version: SCHEMA_VERSION,
            dim: 3,
            step,
            time,
            kinetic: r.f(),
            ledger: -0.0,
            bottom_force: r.v(),
            top_force: r.v(),
            contacts: contacts as u64,
            ..Default::default()
        };
        s.items.push(Err(t));
        s.items.push(Ok((h, g, c)));
    }
    s
}

fn run_info() -> RunInfo {
    RunInfo {
        run_id: "mcap-test".into(),
        dim: 3,
        scene: "synthetic".into(),
        schema_version: SCHEMA_VERSION,
        delivery: "lossless".into(),
    }
}

/// Pushes `s` into `c` as a source would.
fn feed<C: Consumer>(s: &Stream, c: &mut C) -> Result<(), C::Error> {
    c.begin(&run_info())?;
    for i in &s.items {
        match i {
            Ok((h, g, k)) => {
                c.frame(&Frame {
                    header: h,
                    grains: g,
                    contacts: k,
                })?;
            }
            Err(t) => {
                c.thermo(t)?;
            }
        }
    }
    let stats = SourceStats {
        frames: s.frames().count() as u64,
        ..Default::default()
    };
    c.finish(
        &End::Marker {
            step: 1,
            reason: "completed".into(),
        },
        &stats,
    )
}

/// Collects a replayed stream.
#[derive(Default)]
struct Collect {
    info: Option<RunInfo>,
    stream: Stream,
    end: Option<End>,
}

impl Consumer for Collect {
    type Error = std::convert::Infallible;

    fn begin(&mut self, info: &RunInfo) -> Result<(), Self::Error> {
        self.info = Some(info.clone());
        Ok(())
    }
    fn frame(&mut self, f: &Frame<'_>) -> Result<Flow, Self::Error> {
        self.stream
            .items
            .push(Ok((*f.header, f.grains.to_vec(), f.contacts.to_vec())));
        Ok(Flow::Continue)
    }
    fn thermo(&mut self, t: &ThermoRecord) -> Result<Flow, Self::Error> {
        self.stream.items.push(Err(*t));
        Ok(Flow::Continue)
    }
    fn finish(&mut self, end: &End, _: &SourceStats) -> Result<(), Self::Error> {
        self.end = Some(end.clone());
        Ok(())
    }
}

/// A fresh path (the file of an earlier run of the tests is removed: the
/// recorder refuses an existing file).
fn tmp(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("mcap-tests");
    std::fs::create_dir_all(&d).unwrap();
    let p = d.join(name);
    let _ = std::fs::remove_file(&p);
    p
}

/// `s` recorded with the default options to `tmp(name)`, finished: its
/// path and its bytes.
fn recorded(name: &str, s: &Stream) -> (PathBuf, Vec<u8>) {
    let path = tmp(name);
    drop(write(&path, s, RecordOptions::default()));
    let bytes = std::fs::read(&path).unwrap();
    (path, bytes)
}

fn write(path: &Path, s: &Stream, opts: RecordOptions) -> McapRecorder {
    let mut rec = McapRecorder::create(path, opts).unwrap();
    feed(s, &mut rec).unwrap();
    rec
}

fn replay(path: &Path) -> anyhow::Result<(Collect, End, SourceStats)> {
    let mut src = ReplaySource::open(path)?;
    let mut c = Collect::default();
    let (end, stats) = src.run(&mut c)?;
    Ok((c, end, stats))
}

#[test]
fn round_trip_is_bit_identical_for_every_compression() {
    let s = synthetic(6, 40, 7);
    for (name, compression) in [
        ("zstd", record::Compression::Zstd),
        ("lz4", record::Compression::Lz4),
        ("none", record::Compression::None),
    ] {
        let path = tmp(&format!("round_trip_{name}.mcap"));
        let opts = RecordOptions {
            compression,
            point_cloud: true,
            scene_text: Some("[scene]\nname = \"synthetic\"\n".into()),
            ..Default::default()
        };
        drop(write(&path, &s, opts));
        let (c, end, stats) = replay(&path).unwrap();
        assert_eq!(end, End::EndOfFile { complete: true }, "{name}");
        assert_eq!(c.end, Some(End::EndOfFile { complete: true }));
        assert_eq!(stats.frames, 6);
        assert_eq!(stats.thermo, 6);
        assert_eq!(stats.missed, 1, "the gap in the frame index is counted");
        assert_eq!(c.stream.items.len(), s.items.len());
        assert!(c.stream.bytes() == s.bytes(), "{name}: records differ");
        let info = c.info.unwrap();
        assert_eq!(info.run_id, "mcap-test");
        assert_eq!(info.scene, "synthetic");
        assert_eq!(info.dim, 3);
        assert_eq!(info.delivery, "recorded");
        assert_eq!(info.schema_version, SCHEMA_VERSION);
        let src = ReplaySource::open(&path).unwrap();
        assert_eq!(
            src.metadata().get("scene_text").map(String::as_str),
            Some("[scene]\nname = \"synthetic\"\n")
        );
        assert_eq!(
            src.metadata().get("software_version").map(String::as_str),
            Some(env!("CARGO_PKG_VERSION"))
        );
    }
}

#[test]
fn info_describes_the_recording_and_reports_are_stored() {
    let s = synthetic(4, 10, 3);
    let path = tmp("info.mcap");
    let mut rec = McapRecorder::create(
        &path,
        RecordOptions {
            defer_close: true,
            ..Default::default()
        },
    )
    .unwrap();
    feed(&s, &mut rec).unwrap();
    rec.write_report("profiles", &serde_json::json!({"y": [0.5, 1.5]}))
        .unwrap();
    rec.write_report("summary", &serde_json::json!({"r": 0.25}))
        .unwrap();
    assert!(rec.write_report("../x", &serde_json::json!(1)).is_err());
    rec.close().unwrap();
    let i = record::info(&path).unwrap();
    assert!(i.complete);
    assert_eq!(i.frames, 4);
    assert_eq!(i.thermo, 4);
    assert_eq!(i.run_id, "mcap-test");
    assert_eq!(i.scene, "synthetic");
    assert_eq!(i.schema_version, Some(SCHEMA_VERSION));
    assert_eq!(i.frame_range, Some((0, 4)));
    assert_eq!(i.step_range, Some((0, 300)));
    assert_eq!(i.time_range, Some((0.0, 0.3)));
    assert_eq!(i.log_time_range, Some((0, 300_000_000)));
    assert_eq!(
        i.reports,
        vec!["profiles".to_string(), "summary".to_string()]
    );
    assert_eq!(i.end.get("end").map(String::as_str), Some("marker"));
    let topics: Vec<(&str, u64)> = i
        .channels
        .iter()
        .map(|c| (c.topic.as_str(), c.messages))
        .collect();
    assert_eq!(
        topics,
        vec![
            ("/grainflow/thermo", 4),
            ("/grainflow/header", 4),
            ("/grainflow/grains", 4),
            ("/grainflow/contacts", 4),
            ("/grainflow/profiles", 1),
            ("/grainflow/summary", 1),
        ]
    );
    let text = i.to_string();
    assert!(
        text.contains("frames:         4") && text.contains("complete"),
        "{text}"
    );
    // Replay skips the reports and still delivers every frame.
    let (c, _, _) = replay(&path).unwrap();
    assert!(c.stream.bytes() == s.bytes());
}

/// A finished recording is indexed for seeking readers: its summary's
/// statistics count what a linear read finds, one chunk index per chunk
/// leads to every message (in file order), and the metadata indexes to
/// both metadata records.
#[test]
fn the_summary_indexes_every_chunk_and_metadata_record() {
    for compression in [
        record::Compression::Zstd,
        record::Compression::Lz4,
        record::Compression::None,
    ] {
        let s = synthetic(6, 20, 9);
        let path = tmp(&format!("indexed_{compression:?}.mcap"));
        let mut rec = McapRecorder::create(
            &path,
            RecordOptions {
                compression,
                defer_close: true,
                ..Default::default()
            },
        )
        .unwrap();
        feed(&s, &mut rec).unwrap();
        rec.write_report("profiles", &serde_json::json!({"y": [1]}))
            .unwrap();
        rec.close().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
        let linear: Vec<(String, u64, Vec<u8>)> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(|m| {
                let m = m.unwrap();
                (m.channel.topic.clone(), m.log_time, m.data.to_vec())
            })
            .collect();
        let mut indexed = Vec::new();
        for ci in &summary.chunk_indexes {
            for m in summary.stream_chunk(&bytes, ci).unwrap() {
                let m = m.unwrap();
                indexed.push((m.channel.topic.clone(), m.log_time, m.data.to_vec()));
            }
        }
        assert_eq!(indexed, linear, "{compression:?}");
        let stats = summary.stats.as_ref().unwrap();
        assert_eq!(stats.message_count, linear.len() as u64);
        assert_eq!(stats.chunk_count as usize, summary.chunk_indexes.len());
        // The schemas' and channels' chunk, one per frame (the thermo
        // record before a frame shares its chunk), the report's.
        assert_eq!(summary.chunk_indexes.len(), 1 + 6 + 1, "{compression:?}");
        let info = record::info(&path).unwrap();
        for c in &info.channels {
            let id = summary
                .channels
                .values()
                .find(|ch| ch.topic == c.topic)
                .unwrap()
                .id;
            assert_eq!(stats.channel_message_counts[&id], c.messages, "{}", c.topic);
        }
        let mut names: Vec<String> = summary
            .metadata_indexes
            .iter()
            .map(|i| mcap::read::metadata(&bytes, i).unwrap().name)
            .collect();
        names.sort();
        assert_eq!(names, ["grainflow", "grainflow.end"]);
    }
}

#[test]
fn truncated_files_recover_every_complete_frame() {
    let s = synthetic(8, 30, 11);
    let (_, full) = recorded("full.mcap", &s);
    // Cut at a spread of offsets: in the header, in the middle of chunks, in
    // the summary.
    let mut last_recovered = 0;
    let mut seen_partial = false;
    let mut recovered = Vec::new();
    for frac in [0.02, 0.13, 0.31, 0.5, 0.77, 0.9, 0.97, 0.999] {
        let cut = ((full.len() as f64 * frac) as usize).max(9);
        let p = tmp(&format!("cut_{cut}.mcap"));
        std::fs::write(&p, &full[..cut]).unwrap();
        let r = ReplaySource::open(&p)
            .map_err(anyhow::Error::from)
            .and_then(|mut src| {
                src.warn = false;
                let mut c = Collect::default();
                let (end, stats) = src.run(&mut c)?;
                Ok((c, end, stats))
            });
        match r {
            Ok((c, end, stats)) => {
                assert_eq!(end, End::EndOfFile { complete: false }, "cut at {cut}");
                assert_eq!(c.end, Some(End::EndOfFile { complete: false }));
                let n = stats.frames as usize;
                assert!(n >= last_recovered, "more bytes never recover fewer frames");
                last_recovered = n;
                recovered.push((cut, n));
                seen_partial |= n > 0 && n < 8;
                // What is recovered is exactly the stream's prefix.
                let got = c.stream.bytes();
                assert!(s.bytes().starts_with(&got), "cut at {cut}: not a prefix");
                let want = Stream {
                    items: s.frames().take(n).cloned().map(Ok).collect(),
                };
                let got_frames = Stream {
                    items: c.stream.frames().cloned().map(Ok).collect(),
                };
                assert!(got_frames.bytes() == want.bytes(), "cut at {cut}: frames");
                // info agrees and says truncated.
                let i = record::info(&p).unwrap();
                assert!(!i.complete && i.truncation.is_some());
                assert_eq!(i.frames, stats.frames);
            }
            Err(e) => {
                // Only a cut before the run metadata may fail to open.
                let m = format!("{e:#}");
                assert!(m.contains(&p.display().to_string()), "{m}");
                assert!(
                    m.contains("truncated before its run metadata")
                        || m.contains("shorter than an MCAP header"),
                    "cut at {cut} of {}: {m}",
                    full.len()
                );
                assert_eq!(last_recovered, 0, "cut at {cut}: {m}");
            }
        }
    }
    println!("recovered frames by cut: {recovered:?}");
    assert!(seen_partial, "some cut recovered part of the frames");
    assert_eq!(last_recovered, 8, "a cut in the summary keeps every frame");
}

#[test]
fn bad_files_give_errors_naming_the_file() {
    let not_mcap = tmp("not_mcap.mcap");
    std::fs::write(&not_mcap, b"this is a text file, not a recording\n").unwrap();
    let e = format!("{:#}", ReplaySource::open(&not_mcap).err().unwrap());
    assert!(
        e.contains(&not_mcap.display().to_string()) && e.contains("not an MCAP file"),
        "{e}"
    );
    let e = format!("{:#}", record::info(&not_mcap).unwrap_err());
    assert!(e.contains(&not_mcap.display().to_string()), "{e}");

    let empty = tmp("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    let e = format!("{:#}", ReplaySource::open(&empty).err().unwrap());
    assert!(
        e.contains(&empty.display().to_string()) && e.contains("not an MCAP file"),
        "{e}"
    );

    let missing = tmp("does_not_exist.mcap");
    let e = format!("{:#}", ReplaySource::open(&missing).err().unwrap());
    assert!(e.contains(&missing.display().to_string()), "{e}");

    // A byte flipped in the middle of the data: the chunk CRC catches it.
    let s = synthetic(6, 30, 5);
    let (_, mut bytes) = recorded("good.mcap", &s);
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x5a;
    let bad = tmp("corrupted.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    let e = format!("{:#}", replay(&bad).err().unwrap());
    assert!(
        e.contains(&bad.display().to_string()) && e.contains("corrupted"),
        "{e}"
    );
    let e = format!("{:#}", record::info(&bad).unwrap_err());
    assert!(e.contains(&bad.display().to_string()), "{e}");

    // A valid MCAP file that is not a grainflow recording.
    let other = tmp("other.mcap");
    {
        let mut w = mcap::Writer::new(std::io::BufWriter::new(
            std::fs::File::create(&other).unwrap(),
        ))
        .unwrap();
        w.finish().unwrap();
    }
    let e = format!("{:#}", ReplaySource::open(&other).err().unwrap());
    assert!(
        e.contains(&other.display().to_string()) && e.contains("not a grainflow recording"),
        "{e}"
    );
}

#[test]
fn a_newer_schema_version_is_refused_naming_both() {
    let mut s = synthetic(2, 5, 9);
    for i in s.items.iter_mut() {
        match i {
            Ok((h, _, _)) => h.schema_version = SCHEMA_VERSION + 1,
            Err(t) => t.schema_version = SCHEMA_VERSION + 1,
        }
    }
    let p = tmp("newer.mcap");
    let mut rec = McapRecorder::create(&p, RecordOptions::default()).unwrap();
    // Recorded by a (pretend) newer build: its run metadata says so too, but
    // the headers alone must be enough, so begin() is told version 0 (unknown).
    rec.begin(&RunInfo {
        schema_version: 0,
        ..run_info()
    })
    .unwrap();
    for (h, g, c) in s.frames() {
        rec.frame(&Frame {
            header: h,
            grains: g,
            contacts: c,
        })
        .unwrap();
    }
    rec.finish(&End::Stopped, &SourceStats::default()).unwrap();
    let e = replay(&p).err().unwrap();
    let m = format!("{e:#}");
    assert!(
        m.contains(&format!("schema version {}", SCHEMA_VERSION + 1))
            && m.contains(&format!("schema version {SCHEMA_VERSION}"))
            && m.contains(&p.display().to_string()),
        "{m}"
    );
}

#[test]
fn python_reader_decodes_the_recording() {
    let s = synthetic(3, 25, 21);
    let path = tmp("python.mcap");
    drop(write(&path, &s, RecordOptions::default()));
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/python/read_mcap.py");
    let out = std::process::Command::new("python3")
        .arg(script)
        .arg(&path)
        .output();
    let out = match out {
        Ok(o) => o,
        Err(e) => panic!(
            "cannot run python3 ({e}); the interoperability test needs Python 3 with: pip install mcap mcap-protobuf-support numpy"
        ),
    };
    assert!(
        out.status.success(),
        "tests/python/read_mcap.py failed (status {:?}); if packages are missing: pip install mcap mcap-protobuf-support numpy\n{}",
        out.status.code(),
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["metadata"]["run_id"], "mcap-test");
    assert_eq!(v["metadata"]["schema_version"], SCHEMA_VERSION.to_string());
    let frames = v["frames"].as_array().unwrap();
    let want: Vec<_> = s.frames().collect();
    assert_eq!(frames.len(), want.len());
    let bits = |x: &serde_json::Value| x.as_f64().unwrap().to_bits();
    let mut compared = 0;
    for (f, (h, g, c)) in frames.iter().zip(want) {
        assert_eq!(f["frame_index"], h.frame_index);
        assert_eq!(f["step"], h.step);
        assert_eq!(bits(&f["time"]), h.time.to_bits());
        assert_eq!(f["log_time"], record::writer::sim_time_ns(h.time));
        assert_eq!(f["grain_count"], h.grain_count);
        assert_eq!(f["contact_count"], h.contact_count);
        for (k, gr) in g.iter().enumerate() {
            assert_eq!(f["grain_ids"][k], gr.id);
            for d in 0..3 {
                assert_eq!(bits(&f["positions"][k][d]), gr.position[d].to_bits());
                assert_eq!(bits(&f["velocities"][k][d]), gr.velocity[d].to_bits());
                compared += 2;
            }
        }
        for (k, cr) in c.iter().enumerate() {
            assert_eq!(f["contact_ij"][k][0], cr.i);
            assert_eq!(f["contact_ij"][k][1], cr.j);
            for d in 0..3 {
                assert_eq!(bits(&f["forces"][k][d]), cr.force[d].to_bits());
                compared += 1;
            }
        }
        assert_eq!(f["positions"].as_array().unwrap().len(), g.len());
        assert_eq!(f["forces"].as_array().unwrap().len(), c.len());
    }
    assert!(compared > 0);
}

/// A consumer that stops (or fails) at its `n`-th frame.
struct StopAt {
    n: u64,
    fail: bool,
    frames: u64,
    end: Option<End>,
}

impl Consumer for StopAt {
    type Error = anyhow::Error;

    fn begin(&mut self, _: &RunInfo) -> anyhow::Result<()> {
        Ok(())
    }
    fn frame(&mut self, _: &Frame<'_>) -> anyhow::Result<Flow> {
        self.frames += 1;
        if self.frames < self.n {
            Ok(Flow::Continue)
        } else if self.fail {
            anyhow::bail!("consumer failed at frame {}", self.frames)
        } else {
            Ok(Flow::Stop)
        }
    }
    fn thermo(&mut self, _: &ThermoRecord) -> anyhow::Result<Flow> {
        Ok(Flow::Continue)
    }
    fn finish(&mut self, end: &End, _: &SourceStats) -> anyhow::Result<()> {
        self.end = Some(end.clone());
        Ok(())
    }
}

/// The replay reads the file on a second thread, ahead of the consumer
/// (160 messages here, ten times what it holds ready): a consumer that
/// stops or fails at its third frame ends the replay there (no frame more
/// is delivered, the reader does not hang), with the consumer's own error,
/// and a damaged chunk beyond that point is not reported (the consumer
/// never reached it), as when the reading was on the consumer's thread:
/// one far beyond, and one within the frames the reader has read ahead
/// (each frame is a chunk; the reader holds 16 messages, four frames).
#[test]
fn a_consumer_that_stops_or_fails_ends_the_replay_there() {
    let s = synthetic(40, 30, 3);
    let (good, bytes) = recorded("stop_good.mcap", &s);
    let mut paths = vec![good];
    for (name, frac, frames) in [
        ("stop_late.mcap", 0.9, 30..40),
        ("stop_near.mcap", 0.14, 4..8),
    ] {
        let mut damaged = bytes.clone();
        damaged[(bytes.len() as f64 * frac) as usize] ^= 0x5a;
        let bad = tmp(name);
        std::fs::write(&bad, &damaged).unwrap();
        // Where the damage is: the frames a full replay gets before it.
        let mut src = ReplaySource::open(&bad).unwrap();
        let mut c = Collect::default();
        let e = format!("{:#}", anyhow::Error::from(src.run(&mut c).err().unwrap()));
        assert!(
            e.contains("corrupted"),
            "the damage is found when read: {e}"
        );
        let before = c.stream.frames().count();
        assert!(
            frames.contains(&before),
            "{name}: damage after {before} frames"
        );
        paths.push(bad);
    }
    for path in &paths {
        for fail in [false, true] {
            let mut src = ReplaySource::open(path).unwrap();
            let mut c = StopAt {
                n: 3,
                fail,
                frames: 0,
                end: None,
            };
            let r = src.run(&mut c);
            assert_eq!(c.frames, 3, "{} fail {fail}", path.display());
            match r {
                Ok((end, stats)) => {
                    assert!(!fail);
                    assert_eq!(end, End::Stopped);
                    assert_eq!(stats.frames, 3);
                }
                Err(e) => {
                    assert!(fail, "{e:#}");
                    assert_eq!(format!("{e:#}"), "consumer failed at frame 3");
                }
            }
            assert!(c.end.is_some(), "finish was called");
        }
    }
}

/// Throughput figures (printed; no assertion on time). 10 000-grain frames.
#[test]
fn recording_and_replay_throughput_figures() {
    let frames = 20;
    let s = synthetic(frames, 10_000, 1);
    let raw: usize = s
        .frames()
        .map(|(h, g, c)| {
            std::mem::size_of_val(h) + std::mem::size_of_val(&g[..]) + std::mem::size_of_val(&c[..])
        })
        .sum();
    println!(
        "\n| compression | record MB/s | record frames/s | file bytes/frame | raw bytes/frame | ratio | replay frames/s |"
    );
    println!("|---|---|---|---|---|---|---|");
    for (name, compression) in [
        ("zstd-1", record::Compression::Zstd),
        ("lz4", record::Compression::Lz4),
        ("none", record::Compression::None),
    ] {
        let path = tmp(&format!("bench_{name}.mcap"));
        let t0 = Instant::now();
        let rec = write(
            &path,
            &s,
            RecordOptions {
                compression,
                ..Default::default()
            },
        );
        let st = rec.stats();
        drop(rec);
        let dt = t0.elapsed().as_secs_f64();
        let size = std::fs::metadata(&path).unwrap().len();
        let t1 = Instant::now();
        let (c, _, stats) = replay(&path).unwrap();
        let dr = t1.elapsed().as_secs_f64();
        assert_eq!(stats.frames, frames);
        assert_eq!(st.raw_bytes as usize, raw);
        drop(c);
        println!(
            "| {name} | {:.0} | {:.1} | {:.0} | {:.0} | {:.2} | {:.1} |",
            raw as f64 / 1e6 / dt,
            frames as f64 / dt,
            size as f64 / frames as f64,
            raw as f64 / frames as f64,
            size as f64 / raw as f64,
            frames as f64 / dr
        );
    }
}

/// Regression: `McapRecorder::create` truncated an existing file, so
/// `record FILE` or `live --record FILE` replaced the recording of another
/// run. An existing file is refused, naming it, and left intact; only
/// `overwrite` replaces it.
#[test]
fn an_existing_recording_is_refused_and_left_intact() {
    let s = synthetic(3, 8, 13);
    let (path, before) = recorded("existing.mcap", &s);
    let e = format!(
        "{:#}",
        McapRecorder::create(&path, RecordOptions::default())
            .err()
            .expect("an existing file must be refused")
    );
    assert!(
        e.contains(&path.display().to_string()) && e.contains("exists"),
        "{e}"
    );
    let e = format!(
        "{:#}",
        McapRecorder::check_target(&path, false).unwrap_err()
    );
    assert!(e.contains(&path.display().to_string()), "{e}");
    assert!(McapRecorder::check_target(&path, true).is_ok());
    assert_eq!(
        std::fs::read(&path).unwrap(),
        before,
        "the file was touched"
    );
    let (c, _, _) = replay(&path).unwrap();
    assert!(c.stream.bytes() == s.bytes());
    // With overwrite, the file is replaced.
    let s2 = synthetic(2, 8, 17);
    drop(write(
        &path,
        &s2,
        RecordOptions {
            overwrite: true,
            ..Default::default()
        },
    ));
    let (c, _, _) = replay(&path).unwrap();
    assert!(c.stream.bytes() == s2.bytes());
}

/// Regression: after a failed write (`/dev/full`), the next call
/// (`write_report` in `live --record`) failed with only "an earlier write
/// failed", and that replaced the real error: "No space left on device" was
/// never shown. Every later call repeats the first error with its cause.
#[test]
fn a_failed_write_keeps_its_cause_for_every_later_call() {
    let full = Path::new("/dev/full");
    if !full.exists() {
        eprintln!("no /dev/full here: skipped");
        return;
    }
    let mut rec = McapRecorder::create(
        full,
        RecordOptions {
            overwrite: true,
            defer_close: true,
            ..Default::default()
        },
    )
    .unwrap();
    let s = synthetic(2, 8, 19);
    let e = feed(&s, &mut rec).expect_err("writing to /dev/full must fail");
    let first = format!("{:#}", anyhow::Error::from(e));
    assert!(
        first.contains("/dev/full") && first.contains("No space left on device"),
        "{first}"
    );
    assert!(rec.failure().is_some());
    let later = format!(
        "{:#}",
        rec.write_report("summary", &serde_json::json!({"r": 1}))
            .unwrap_err()
    );
    assert!(later.contains(&first), "the first error is lost: {later}");
    let closing = format!("{:#}", rec.close().unwrap_err());
    assert!(
        closing.contains(&first),
        "the first error is lost: {closing}"
    );
}

/// Regression: a finalised recording with frames missing a message replayed
/// as `complete: true` with no warning (every second contacts message
/// removed: 20 of 40 frames; no contacts at all: 0 frames), and its end
/// record's frame count was never compared with what was read. Now
/// [`ReplaySource::incomplete`] says what is missing and the replay's exit
/// status is that of a truncated recording.
#[test]
fn incomplete_frames_are_reported_and_give_the_truncated_status() {
    let s = synthetic(8, 6, 23);
    let full = tmp("incomplete_src.mcap");
    drop(write(&full, &s, RecordOptions::default()));
    // The intact recording is not incomplete.
    let mut src = ReplaySource::open(&full).unwrap();
    let (end, _) = src.run(&mut Collect::default()).unwrap();
    assert_eq!(src.incomplete(), None);
    assert_eq!(grainflow_analyzer::cli::replay_exit_code(&end, false), 0);

    let half = tmp("incomplete_half.mcap");
    filtered(&full, &half, |t, k| {
        t != record::topics::CONTACTS || k % 2 == 0
    });
    let mut src = ReplaySource::open(&half).unwrap();
    src.warn = false;
    let (end, stats) = src.run(&mut Collect::default()).unwrap();
    assert_eq!(end, End::EndOfFile { complete: true });
    assert_eq!(stats.frames, 4);
    let m = src.incomplete().expect("frames were dropped").to_string();
    assert!(
        m.contains("4 incomplete frame(s) dropped") && m.contains("counts 8 frames, 4 were read"),
        "{m}"
    );
    assert_eq!(
        grainflow_analyzer::cli::replay_exit_code(&end, src.incomplete().is_some()),
        record::EXIT_TRUNCATED
    );
    // info says so too.
    let i = record::info(&half).unwrap();
    assert_eq!(i.frames, 4);
    let m = i.incomplete.clone().expect("info: frames were dropped");
    assert!(
        m.contains("4 incomplete frame(s)") && m.contains("counts 8 frames, 4 are complete"),
        "{m}"
    );
    assert!(i.to_string().contains("INCOMPLETE"), "{i}");
    assert_eq!(record::info(&full).unwrap().incomplete, None);

    let none = tmp("incomplete_none.mcap");
    filtered(&full, &none, |t, _| t != record::topics::CONTACTS);
    let mut src = ReplaySource::open(&none).unwrap();
    src.warn = false;
    let (_, stats) = src.run(&mut Collect::default()).unwrap();
    assert_eq!(stats.frames, 0);
    let m = src.incomplete().expect("every frame was dropped");
    assert!(
        m.contains("8 incomplete frame(s)") && m.contains("counts 8 frames, 0 were read"),
        "{m}"
    );

    // Whole frames removed (header, grains and contacts): only the end
    // record's count tells.
    let fewer = tmp("incomplete_fewer.mcap");
    filtered(&full, &fewer, |t, k| t == record::topics::THERMO || k != 5);
    let mut src = ReplaySource::open(&fewer).unwrap();
    src.warn = false;
    let (_, stats) = src.run(&mut Collect::default()).unwrap();
    assert_eq!(stats.frames, 7);
    let m = src.incomplete().expect("a frame is missing");
    assert!(m.contains("counts 8 frames, 7 were read"), "{m}");
}

/// Writes a valid MCAP file with a JSON channel on the grainflow header
/// topic (another tool that happens to use the same topic names).
fn foreign_json_header(path: &Path) {
    let mut w = mcap::Writer::new(std::io::BufWriter::new(
        std::fs::File::create(path).unwrap(),
    ))
    .unwrap();
    let schema = w
        .add_schema("Header", "jsonschema", br#"{"type": "object"}"#)
        .unwrap();
    let ch = w
        .add_channel(schema, record::topics::HEADER, "json", &Default::default())
        .unwrap();
    for k in 0..3u32 {
        let data = format!(r#"{{"frame": {k}, "note": "not protobuf"}}"#);
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: ch,
                sequence: k,
                log_time: u64::from(k),
                publish_time: u64::from(k),
            },
            data.as_bytes(),
        )
        .unwrap();
    }
    w.finish().unwrap();
}

/// Regression: a foreign MCAP file with a JSON `/grainflow/header` channel
/// was reported as a "corrupted message", and `info` of a foreign file
/// succeeded with empty fields. Both say it is not a grainflow recording,
/// naming the file, the channel and its encoding.
#[test]
fn a_foreign_mcap_file_is_not_a_grainflow_recording() {
    let p = tmp("foreign_json.mcap");
    foreign_json_header(&p);
    for e in [
        format!("{:#}", replay(&p).err().unwrap()),
        format!("{:#}", record::info(&p).unwrap_err()),
    ] {
        assert!(
            e.contains(&p.display().to_string())
                && e.contains("not a grainflow recording")
                && e.contains("/grainflow/header")
                && e.contains("\"json\"")
                && !e.contains("corrupted"),
            "{e}"
        );
    }
    // An MCAP file with no grainflow content at all.
    let other = tmp("foreign_empty.mcap");
    {
        let mut w = mcap::Writer::new(std::io::BufWriter::new(
            std::fs::File::create(&other).unwrap(),
        ))
        .unwrap();
        w.finish().unwrap();
    }
    let e = format!("{:#}", record::info(&other).unwrap_err());
    assert!(
        e.contains(&other.display().to_string()) && e.contains("not a grainflow recording"),
        "{e}"
    );
}
