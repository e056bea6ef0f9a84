//! `grainflow-sim check`: the derived numbers of a scene, and the time-step guard.

use crate::material::restitution_of_beta;
use crate::packing::contact_time_at_pressure;
use crate::scene::Scene;
use serde::Serialize;

/// Derived numbers of a scene.
#[derive(Clone, Debug, Serialize)]
pub struct Derived {
    /// Contact time scale (s.u.), if the scene has one.
    pub contact_time: Option<f64>,
    /// What the contact time is based on.
    pub contact_time_basis: String,
    /// `t_c/Δt`.
    pub steps_per_contact: Option<f64>,
    /// Largest admissible `Δt` (`t_c/10`).
    pub max_dt: Option<f64>,
    /// Damping prefactor `β = c·A(e)`.
    pub damping_beta: f64,
    /// Effective binary restitution (clamped dashpot).
    pub effective_restitution: f64,
    /// Expected inertial number `U/H · d √(ρ/P)` for sheared cells.
    pub expected_inertial_number: Option<f64>,
    /// Estimated number of grains (free and plate); a float, so that an
    /// absurd scene gives an absurd number rather than a wrapped one.
    pub estimated_grains: f64,
    /// Estimated memory use in bytes.
    pub memory_bytes: f64,
}

/// Most grains a scene may have: grain ids and list indices are `u32`.
pub const MAX_GRAINS: f64 = u32::MAX as f64;

/// The machine's memory in bytes (`MemTotal` of /proc/meminfo), if known;
/// read once per process (every [`System::new`](crate::system::System::new) asks).
pub fn machine_memory() -> Option<f64> {
    static MEMORY: std::sync::OnceLock<Option<f64>> = std::sync::OnceLock::new();
    *MEMORY.get_or_init(|| {
        let text = std::fs::read_to_string("/proc/meminfo").ok()?;
        let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
        let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
        Some(kib * 1024.0)
    })
}

/// Refuses a scene whose grain count or memory estimate exceeds what a run
/// can hold: more than [`MAX_GRAINS`] grains, or more memory than `limit`
/// bytes (`what` names the limit: the machine's memory or `--max-memory`).
///
/// # Errors
/// The message gives the estimate and the limit.
pub fn check_limits(d: &Derived, limit: Option<(f64, &str)>) -> Result<(), String> {
    if d.estimated_grains.is_nan() || d.estimated_grains > MAX_GRAINS {
        return Err(format!(
            "about {:.3e} grains, more than the {} a run can hold (grain ids are 32-bit)",
            d.estimated_grains, MAX_GRAINS as u64
        ));
    }
    if let Some((limit, what)) = limit {
        if d.memory_bytes > limit {
            return Err(format!(
                "about {:.0} grains need about {}, more than {what} ({})",
                d.estimated_grains,
                bytes(d.memory_bytes),
                bytes(limit)
            ));
        }
    }
    Ok(())
}

/// A byte count in GiB, or MiB below one GiB.
fn bytes(b: f64) -> String {
    const MIB: f64 = 1024.0 * 1024.0;
    if b >= 1024.0 * MIB {
        format!("{:.1} GiB", b / (1024.0 * MIB))
    } else {
        format!("{:.1} MiB", b / MIB)
    }
}

/// Computes the derived numbers.
pub fn derive(scene: &Scene) -> Derived {
    let f = &scene.file;
    let m = scene.material();
    let dim = f.dim as usize;
    let e = m.effective_youngs_modulus;
    let rho = m.density;
    let beta = m.damping_beta();
    let (tc, basis) = if f.drive.pressure > 0.0 {
        (
            Some(contact_time_at_pressure(dim, f.drive.pressure, e, rho)),
            format!("pressure P = {:e}", f.drive.pressure),
        )
    } else if f.cell.is_some() {
        let p = 1e-5 * e;
        (
            Some(contact_time_at_pressure(dim, p, e, rho)),
            format!("preparation pressure {p:e}"),
        )
    } else {
        // Hertz collision time at the fastest initial relative speed (d = mean).
        let vmax = f
            .grains
            .iter()
            .map(|g| g.velocity.iter().map(|x| x * x).sum::<f64>().sqrt())
            .fold(0.0, f64::max)
            * 2.0;
        let d = scene.mean_diameter();
        let mass = if dim == 3 {
            rho * std::f64::consts::PI * d.powi(3) / 6.0
        } else {
            rho * std::f64::consts::PI * d * d / 4.0
        };
        let (ms, rs) = (0.5 * mass, 0.25 * d);
        let half_period =
            |delta: f64| std::f64::consts::PI * (ms / (2.0 * e * (rs * delta).sqrt())).sqrt();
        let mut scales: Vec<(f64, String)> = Vec::new();
        if f.drive.gravity > 0.0 {
            // Static contact under the grain's weight.
            let fw = mass * f.drive.gravity;
            let delta = (fw / (4.0 / 3.0 * e * rs.sqrt())).powf(2.0 / 3.0);
            scales.push((half_period(delta), format!("weight m g = {fw:e}")));
        }
        if vmax > 0.0 && vmax.is_finite() {
            scales.push((
                2.868 * (ms * ms / (rs * e * e * vmax)).powf(0.2),
                format!("Hertz collision at relative speed {vmax:e}"),
            ));
        }
        // Grains that start overlapping (explicit scenes are small: pairwise).
        let overlap = initial_overlap(scene);
        if overlap > 0.0 {
            scales.push((half_period(overlap), format!("initial overlap {overlap:e}")));
        }
        match scales.into_iter().min_by(|a, b| a.0.total_cmp(&b.0)) {
            Some((t, why)) => (Some(t), why),
            None => (
                None,
                "no pressure, gravity, motion or overlap: no contact time scale".into(),
            ),
        }
    };
    let (est, h_free) = match &f.cell {
        Some(c) => {
            let area: f64 = c.cross_section.iter().product();
            let vbar = if dim == 3 {
                std::f64::consts::PI / 6.0
            } else {
                std::f64::consts::PI / 4.0
            };
            let phi = if dim == 3 { 0.6 } else { 0.8 };
            let h_free = c.grains as f64 * vbar / (phi * area);
            let tp = c.plate_thickness * (1.0 + c.polydispersity);
            let total = (h_free + 2.0 * tp + 2.0) * phi * area / vbar;
            (total, Some(h_free))
        }
        None => (f.grains.len() as f64, None),
    };
    let inertial = match h_free {
        Some(h) if f.drive.pressure > 0.0 && f.drive.bottom_velocity != 0.0 => {
            Some(f.drive.bottom_velocity.abs() / h * (rho / f.drive.pressure).sqrt())
        }
        _ => None,
    };
    // Grain arrays ~ 30 doubles; ~ 8 listed pairs per grain in 3D (5 in 2D)
    // of ~ 160 bytes (histories, pair constants and forces, the old list's
    // copy and the pair pass's scratch). Measured: 3.3 listed pairs per
    // grain, about 1.4 kB per grain all told, in the 8 000-grain sheared cell.
    let pairs = if dim == 3 { 8 } else { 5 };
    let memory = est * (30 * 8 + pairs * crate::system::PAIR_BYTES) as f64;
    Derived {
        contact_time: tc,
        contact_time_basis: basis,
        steps_per_contact: tc.map(|t| t / f.time.dt),
        max_dt: tc.map(|t| t / 10.0),
        damping_beta: beta,
        effective_restitution: restitution_of_beta(beta, true),
        expected_inertial_number: inertial,
        estimated_grains: est,
        memory_bytes: memory,
    }
}

/// Largest initial overlap between explicit grains (minimum image on periodic
/// axes); 0 for generated cells or scenes of more than 5000 grains.
fn initial_overlap(scene: &Scene) -> f64 {
    let f = &scene.file;
    let Some(b) = &f.box_ else { return 0.0 };
    if f.grains.len() > 5000 {
        return 0.0;
    }
    let mut worst = 0.0f64;
    for (n, a) in f.grains.iter().enumerate() {
        for c in &f.grains[n + 1..] {
            let mut d2 = 0.0;
            for k in 0..a.position.len().min(c.position.len()) {
                let mut dx = a.position[k] - c.position[k];
                if b.periodic.get(k).copied().unwrap_or(false) {
                    let l = b.lengths[k];
                    dx -= l * (dx / l).round();
                }
                d2 += dx * dx;
            }
            worst = worst.max(0.5 * (a.diameter + c.diameter) - d2.sqrt());
        }
    }
    worst
}
