//! Benchmark figures: latency summaries, the per-size comparison, the
//! printed table and the JSON object.

use serde::Serialize;

/// Latency target of the issue at 100 000 grains, µs.
pub const TARGET_LATENCY_US: f64 = 50.0;
/// Speed-up target over the baseline at 100 000 grains.
pub const TARGET_SPEEDUP: f64 = 20.0;
/// Idle CPU target, fraction of a core.
pub const TARGET_IDLE_CORE: f64 = 0.01;
/// Grain count the targets refer to.
pub const TARGET_GRAINS: usize = 100_000;

/// Summary of latency samples, µs.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct LatencySummary {
    /// Samples.
    pub n: usize,
    /// Smallest.
    pub min: f64,
    /// Median.
    pub median: f64,
    /// 99th percentile (nearest rank).
    pub p99: f64,
    /// Largest.
    pub max: f64,
}

impl LatencySummary {
    /// Summarises latencies given in seconds.
    pub fn from_seconds(s: &[f64]) -> Self {
        let mut v: Vec<f64> = s.iter().map(|x| x * 1e6).collect();
        v.sort_by(f64::total_cmp);
        if v.is_empty() {
            return LatencySummary::default();
        }
        LatencySummary {
            n: v.len(),
            min: v[0],
            median: percentile(&v, 0.5),
            p99: percentile(&v, 0.99),
            max: v[v.len() - 1],
        }
    }
}

/// Nearest-rank percentile of sorted values (`q` in `[0, 1]`); the median of
/// an even count is the mean of the middle two.
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    let n = sorted.len();
    if n == 0 {
        return f64::NAN;
    }
    if q == 0.5 {
        return if n % 2 == 1 {
            sorted[n / 2]
        } else {
            0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
        };
    }
    let rank = (q * n as f64).ceil() as usize;
    sorted[rank.clamp(1, n) - 1]
}

/// Figures of one transport at one frame size.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct TransportFigures {
    /// Publish-to-receive latency, µs.
    pub latency_us: LatencySummary,
    /// Frames streamed for the throughput figure.
    pub throughput_frames: u64,
    /// Delivered frames per second.
    pub frames_per_s: f64,
    /// Delivered bytes (header + records) per second, GB/s (10⁹).
    pub gb_per_s: f64,
    /// Warm-up frames checked against their checksum in the peer.
    pub verified_frames: u64,
}

/// One frame size.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct SizeFigures {
    /// Grains per frame.
    pub grains: usize,
    /// Contacts per frame.
    pub contacts: usize,
    /// Bytes per frame (header + records; the encoding has the same size).
    pub frame_bytes: usize,
    /// iceoryx2 shared memory.
    pub iceoryx2: TransportFigures,
    /// Serialisation + Unix domain socket.
    pub baseline: TransportFigures,
    /// Baseline median latency / iceoryx2 median latency.
    pub speedup_median: f64,
    /// Baseline p99 latency / iceoryx2 p99 latency.
    pub speedup_p99: f64,
    /// iceoryx2 frames/s / baseline frames/s.
    pub throughput_ratio: f64,
}

impl SizeFigures {
    /// Fills in the ratios.
    pub fn new(
        grains: usize,
        contacts: usize,
        frame_bytes: usize,
        iceoryx2: TransportFigures,
        baseline: TransportFigures,
    ) -> Self {
        SizeFigures {
            grains,
            contacts,
            frame_bytes,
            speedup_median: baseline.latency_us.median / iceoryx2.latency_us.median,
            speedup_p99: baseline.latency_us.p99 / iceoryx2.latency_us.p99,
            throughput_ratio: iceoryx2.frames_per_s / baseline.frames_per_s,
            iceoryx2,
            baseline,
        }
    }
}

/// CPU use of an idle subscriber process.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct IdleCpu {
    /// Which process.
    pub process: String,
    /// Interval measured, s.
    pub seconds: f64,
    /// CPU seconds (utime + stime of /proc/PID/stat, clock-tick resolution).
    pub cpu_seconds_stat: f64,
    /// The same as a fraction of one core.
    pub core_fraction_stat: f64,
    /// CPU seconds from /proc/PID/task/*/schedstat (nanosecond resolution).
    pub cpu_seconds_schedstat: f64,
    /// The same as a fraction of one core.
    pub core_fraction_schedstat: f64,
    /// Clock ticks per second of /proc/PID/stat.
    pub clock_ticks_per_s: u64,
}

/// The real analyzer attached to an idle publisher.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct AnalyzerIdle {
    /// Its CPU use while the publisher published nothing.
    pub cpu: IdleCpu,
    /// Exit code after the publisher was dropped (3: publisher lost).
    pub exit_code: Option<i32>,
    /// Seconds from dropping the publisher to the analyzer's exit.
    pub exit_after_s: f64,
}

/// Whether a target was met.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Targets {
    /// iceoryx2 median latency at 100 000 grains, µs (`None`: not measured).
    pub latency_us_at_100k: Option<f64>,
    /// Under 50 µs.
    pub latency_met: Option<bool>,
    /// Median speed-up over the baseline at 100 000 grains.
    pub speedup_at_100k: Option<f64>,
    /// At least 20×.
    pub speedup_met: Option<bool>,
    /// Idle subscriber CPU, fraction of a core (the real analyzer if measured).
    pub idle_core_fraction: Option<f64>,
    /// Under 1 %.
    pub idle_met: Option<bool>,
}

/// All figures of one benchmark run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BenchResults {
    /// Quick mode.
    pub quick: bool,
    /// Logical CPUs of the machine.
    pub cpus: usize,
    /// The clock of the latencies.
    pub clock: String,
    /// The baseline's encoding and transport.
    pub baseline: String,
    /// Pause after each acknowledged latency frame, ms.
    pub pause_ms: f64,
    /// Per frame size.
    pub sizes: Vec<SizeFigures>,
    /// Idle CPU of the benchmark's own subscriber (mirrors the live source).
    pub idle_peer: Option<IdleCpu>,
    /// Idle CPU of the real `grainflow-analyze live`.
    pub idle_analyzer: Option<AnalyzerIdle>,
    /// The targets.
    pub targets: Targets,
}

impl BenchResults {
    /// Evaluates the targets from the figures.
    pub fn targets(&self) -> Targets {
        let at = self.sizes.iter().find(|s| s.grains == TARGET_GRAINS);
        let lat = at.map(|s| s.iceoryx2.latency_us.median);
        let sp = at.map(|s| s.speedup_median);
        let idle = self
            .idle_analyzer
            .as_ref()
            .map(|a| a.cpu.core_fraction_schedstat)
            .or(self.idle_peer.as_ref().map(|p| p.core_fraction_schedstat));
        Targets {
            latency_us_at_100k: lat,
            latency_met: lat.map(|l| l < TARGET_LATENCY_US),
            speedup_at_100k: sp,
            speedup_met: sp.map(|s| s >= TARGET_SPEEDUP),
            idle_core_fraction: idle,
            idle_met: idle.map(|f| f < TARGET_IDLE_CORE),
        }
    }

    /// The table and the target lines, for humans.
    pub fn table(&self) -> String {
        let mut o = String::new();
        o.push_str(&format!(
            "{:>7} {:>8} {:>8} | {:>21} | {:>21} | {:>8} | {:>17} | {:>17}\n",
            "grains",
            "contacts",
            "frame MB",
            "iceoryx2 lat µs",
            "baseline lat µs",
            "speed-up",
            "iceoryx2 frames/s",
            "baseline frames/s"
        ));
        o.push_str(&format!(
            "{:>7} {:>8} {:>8} | {:>10} {:>10} | {:>10} {:>10} | {:>8} | {:>9} {:>7} | {:>9} {:>7}\n",
            "", "", "", "median", "p99", "median", "p99", "median", "", "GB/s", "", "GB/s"
        ));
        for s in &self.sizes {
            o.push_str(&format!(
                "{:>7} {:>8} {:>8.2} | {:>10.1} {:>10.1} | {:>10.1} {:>10.1} | {:>7.1}× | {:>9.0} {:>7.2} | {:>9.0} {:>7.2}\n",
                s.grains,
                s.contacts,
                s.frame_bytes as f64 / 1e6,
                s.iceoryx2.latency_us.median,
                s.iceoryx2.latency_us.p99,
                s.baseline.latency_us.median,
                s.baseline.latency_us.p99,
                s.speedup_median,
                s.iceoryx2.frames_per_s,
                s.iceoryx2.gb_per_s,
                s.baseline.frames_per_s,
                s.baseline.gb_per_s,
            ));
        }
        let t = &self.targets;
        let verdict = |m: Option<bool>| match m {
            Some(true) => "met",
            Some(false) => "NOT met",
            None => "not measured",
        };
        o.push_str(&format!(
            "target: iceoryx2 latency under {TARGET_LATENCY_US} µs at {TARGET_GRAINS} grains: {} ({})\n",
            t.latency_us_at_100k
                .map_or("-".to_string(), |l| format!("median {l:.1} µs")),
            verdict(t.latency_met)
        ));
        o.push_str(&format!(
            "target: at least {TARGET_SPEEDUP}× faster than the baseline at {TARGET_GRAINS} grains: {} ({})\n",
            t.speedup_at_100k
                .map_or("-".to_string(), |s| format!("{s:.0}× (median latency)")),
            verdict(t.speedup_met)
        ));
        for c in self
            .idle_peer
            .iter()
            .chain(self.idle_analyzer.as_ref().map(|a| &a.cpu))
        {
            o.push_str(&format!(
                "idle CPU of {} over {:.1} s: {:.3} % of a core (schedstat), {:.2} % (stat, {} ticks/s)\n",
                c.process,
                c.seconds,
                100.0 * c.core_fraction_schedstat,
                100.0 * c.core_fraction_stat,
                c.clock_ticks_per_s
            ));
        }
        if let Some(a) = &self.idle_analyzer {
            o.push_str(&format!(
                "analyzer after the publisher was dropped: exit code {} after {:.2} s (3 = publisher lost)\n",
                a.exit_code.map_or("none (killed)".to_string(), |c| c.to_string()),
                a.exit_after_s
            ));
        }
        o.push_str(&format!(
            "target: idle subscriber under {:.0} % of a core: {} ({})\n",
            100.0 * TARGET_IDLE_CORE,
            t.idle_core_fraction
                .map_or("-".to_string(), |f| format!("{:.3} %", 100.0 * f)),
            verdict(t.idle_met)
        ));
        o
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles() {
        let v: Vec<f64> = (1..=200).map(f64::from).collect();
        assert_eq!(percentile(&v, 0.5), 100.5);
        assert_eq!(percentile(&v, 0.99), 198.0);
        assert_eq!(percentile(&[3.0], 0.99), 3.0);
        let s = LatencySummary::from_seconds(&[3e-6, 1e-6, 2e-6]);
        assert_eq!((s.n, s.median), (3, 2.0));
        assert!((s.min - 1.0).abs() < 1e-9 && (s.max - 3.0).abs() < 1e-9);
    }

    #[test]
    fn table_has_a_row_per_size_and_the_verdicts() {
        let fig = |med: f64| TransportFigures {
            latency_us: LatencySummary {
                n: 10,
                min: med,
                median: med,
                p99: 2.0 * med,
                max: 3.0 * med,
            },
            throughput_frames: 10,
            frames_per_s: 1e6 / med,
            gb_per_s: 1.0,
            verified_frames: 5,
        };
        let mut r = BenchResults {
            quick: false,
            cpus: 2,
            clock: "CLOCK_MONOTONIC".into(),
            baseline: "uds".into(),
            pause_ms: 1.0,
            sizes: vec![
                SizeFigures::new(1000, 3000, 480_312, fig(10.0), fig(100.0)),
                SizeFigures::new(100_000, 300_000, 48_000_312, fig(20.0), fig(60_000.0)),
            ],
            idle_peer: None,
            idle_analyzer: None,
            targets: Targets::default(),
        };
        r.targets = r.targets();
        assert_eq!(r.targets.latency_met, Some(true));
        assert_eq!(r.targets.speedup_at_100k, Some(3000.0));
        let t = r.table();
        assert!(t.contains(" 100000   300000    48.00 |"), "{t}");
        assert!(t.contains("3000.0×"), "{t}");
        assert!(t.contains("median 20.0 µs (met)"), "{t}");
        assert!(t.contains("under 1 % of a core: - (not measured)"), "{t}");
        let json = serde_json::to_value(&r).unwrap();
        assert_eq!(json["sizes"][1]["speedup_median"], 3000.0);
    }
}
