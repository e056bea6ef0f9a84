//! Scene files: the TOML input layer (versioned, `deny_unknown_fields`).
//!
//! A scene either lists its grains (`[box]` + `[[grain]]`) or asks for a
//! generated shear cell (`[cell]`, see [`crate::packing`]). Keys are the
//! snake_case names of the simulator issue's scene format. Every error names
//! the file and the key, and the line where the key is written.
//!
//! Defaults live here, in one place (simulator/README.md, Units and default material).

use crate::material::{DampingConvention, Material};
use crate::math::{Dim, Vect};
use crate::packing::{self, CellParams};
use crate::setup::{gravity_vector, Drive, GrainInit, Kind, Setup, SetupError, Wall};
use serde::Deserialize;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// The scene format version this build reads.
pub const SCENE_VERSION: u32 = 1;

/// A scene that cannot be used.
#[derive(Debug, Error)]
pub enum SceneError {
    /// The file cannot be read.
    #[error("{file}: cannot read: {error}")]
    Io {
        /// File.
        file: String,
        /// Cause.
        error: std::io::Error,
    },
    /// TOML syntax, unknown key or wrong type (the message carries line and key).
    #[error("{file}: {message}")]
    Parse {
        /// File.
        file: String,
        /// Parser message.
        message: String,
    },
    /// A value out of range.
    #[error("{file}:{line}: key `{key}`: {message}")]
    Invalid {
        /// File.
        file: String,
        /// Line of the key (0 when it is not written in the file).
        line: usize,
        /// Dotted key.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// The setup derived from the scene is not simulable.
    #[error("{file}: {error}")]
    Setup {
        /// File.
        file: String,
        /// Cause.
        error: SetupError,
    },
    /// Packing generation failed.
    #[error("{file}: generating the cell: {message}")]
    Packing {
        /// File.
        file: String,
        /// What failed.
        message: String,
    },
}

fn d_restitution() -> f64 {
    0.7
}
fn d_damping() -> String {
    "paper".into()
}
fn d_at() -> f64 {
    0.25
}
fn d_friction() -> f64 {
    0.15
}
fn d_one() -> f64 {
    1.0
}
fn d_nu() -> f64 {
    0.3
}
fn d_density() -> f64 {
    6.0 / std::f64::consts::PI
}
fn d_dt() -> f64 {
    0.2
}
fn d_servo() -> f64 {
    10.0
}
fn d_thermo() -> u64 {
    1000
}
fn d_poly() -> f64 {
    0.15
}
fn d_plate() -> f64 {
    1.5
}
fn d_seed() -> u64 {
    1
}
fn d_skin() -> f64 {
    0.15
}

/// `[material]`.
#[derive(Clone, Debug, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct MaterialSection {
    /// `e`.
    #[serde(default = "d_restitution")]
    pub restitution: f64,
    /// `paper | tsuji | exact | none`.
    #[serde(default = "d_damping")]
    pub damping: String,
    /// `A_t`.
    #[serde(default = "d_at")]
    pub tangential_damping_ratio: f64,
    /// `μ_g`.
    #[serde(default = "d_friction")]
    pub friction: f64,
    /// `E*`.
    #[serde(default = "d_one")]
    pub effective_youngs_modulus: f64,
    /// `ν`.
    #[serde(default = "d_nu")]
    pub poisson_ratio: f64,
    /// `ρ`.
    #[serde(default = "d_density")]
    pub density: f64,
}

impl Default for MaterialSection {
    fn default() -> Self {
        toml::from_str("").expect("defaults")
    }
}

/// `[time]`.
#[derive(Clone, Debug, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct TimeSection {
    /// Time step.
    #[serde(default = "d_dt")]
    pub dt: f64,
    /// Number of steps.
    pub steps: u64,
}

/// `[box]`.
#[derive(Clone, Debug, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct BoxSection {
    /// Box lengths (`dim` entries).
    pub lengths: Vec<f64>,
    /// Periodicity per axis (`dim` entries).
    pub periodic: Vec<bool>,
    /// Flat walls: `"y-min"`, `"y-max"`, ...
    #[serde(default)]
    pub walls: Vec<String>,
}

/// `[[grain]]`.
#[derive(Clone, Debug, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct GrainEntry {
    /// Optional id (default: the entry's index).
    pub id: Option<u32>,
    /// Position.
    pub position: Vec<f64>,
    /// Velocity.
    #[serde(default)]
    pub velocity: Vec<f64>,
    /// Angular velocity: 3 entries in 3D; 1 (or 3 with only z non-zero) in 2D.
    #[serde(default)]
    pub angular_velocity: Vec<f64>,
    /// Diameter.
    pub diameter: f64,
}

/// `[cell]`: a generated shear cell.
#[derive(Clone, Debug, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct CellSection {
    /// `L_x, L_z` (`L_x` alone in 2D).
    pub cross_section: Vec<f64>,
    /// Number of free grains.
    pub grains: usize,
    /// Diameters uniform in `1 ± polydispersity`.
    #[serde(default = "d_poly")]
    pub polydispersity: f64,
    /// Plate thickness in units of the largest diameter (at least 1.5).
    #[serde(default = "d_plate")]
    pub plate_thickness: f64,
    /// Seed of the packing.
    #[serde(default = "d_seed")]
    pub seed: u64,
}

/// `[drive]`.
#[derive(Clone, Debug, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct DriveSection {
    /// `U` (bottom plate moves at `−U`).
    #[serde(default)]
    pub bottom_velocity: f64,
    /// `P`.
    #[serde(default)]
    pub pressure: f64,
    /// `γ_sc`.
    #[serde(default = "d_servo")]
    pub servo_damping: f64,
    /// `g`.
    #[serde(default)]
    pub gravity: f64,
    /// `ψ` in degrees, counter-clockwise from −y.
    #[serde(default)]
    pub gravity_angle_deg: f64,
}

impl Default for DriveSection {
    fn default() -> Self {
        toml::from_str("").expect("defaults")
    }
}

/// `[output]`.
#[derive(Clone, Debug, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct OutputSection {
    /// Thermo record cadence in steps.
    #[serde(default = "d_thermo")]
    pub thermo_every: u64,
}

impl Default for OutputSection {
    fn default() -> Self {
        toml::from_str("").expect("defaults")
    }
}

/// `[neighbor]`.
#[derive(Clone, Debug, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct NeighborSection {
    /// Verlet skin in units of the mean diameter.
    #[serde(default = "d_skin")]
    pub skin: f64,
}

impl Default for NeighborSection {
    fn default() -> Self {
        toml::from_str("").expect("defaults")
    }
}

/// A parsed scene file.
#[derive(Clone, Debug, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    /// Format version (must be [`SCENE_VERSION`]).
    pub version: u32,
    /// Scene name.
    pub name: String,
    /// Free text.
    #[serde(default)]
    pub description: Option<String>,
    /// 2 or 3.
    pub dim: u8,
    /// Material.
    #[serde(default)]
    pub material: MaterialSection,
    /// Time.
    pub time: TimeSection,
    /// Explicit box.
    #[serde(rename = "box")]
    pub box_: Option<BoxSection>,
    /// Explicit grains.
    #[serde(default, rename = "grain")]
    pub grains: Vec<GrainEntry>,
    /// Generated cell.
    pub cell: Option<CellSection>,
    /// Drive.
    #[serde(default)]
    pub drive: DriveSection,
    /// Output.
    #[serde(default)]
    pub output: OutputSection,
    /// Neighbour list.
    #[serde(default)]
    pub neighbor: NeighborSection,
    /// The contact law's sub-models by name.
    #[serde(default)]
    pub contact: ContactSection,
}

fn d_normal_model() -> String {
    crate::contact::NORMAL_MODELS[0].into()
}
fn d_damping_model() -> String {
    crate::contact::DAMPING_MODELS[0].into()
}
fn d_tangential_model() -> String {
    crate::contact::TANGENTIAL_MODELS[0].into()
}

/// `[contact]`: the contact law as a composition of named sub-models
/// (LAMMPS GRANULAR's design). Defaults: `normal = "hertz"`,
/// `damping = "tsuji"`, `tangential = "mindlin"` (the law of simulator/README.md, Contact law);
/// `tangential = "none"` is the frictionless law (with `material.friction = 0`).
#[derive(Clone, Debug, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct ContactSection {
    /// Normal sub-model (`hertz`).
    #[serde(default = "d_normal_model")]
    pub normal: String,
    /// Damping sub-model (`tsuji`).
    #[serde(default = "d_damping_model")]
    pub damping: String,
    /// Tangential sub-model (`mindlin` or `none`).
    #[serde(default = "d_tangential_model")]
    pub tangential: String,
}

impl Default for ContactSection {
    fn default() -> Self {
        toml::from_str("").expect("defaults")
    }
}

/// A scene with its origin.
#[derive(Clone, Debug)]
pub struct Scene {
    /// The parsed file.
    pub file: SceneFile,
    /// Where it came from (for messages).
    pub path: String,
    /// Its full text.
    pub text: String,
}

/// Line (1-based) where `key` is assigned inside `[table]` (or at top level
/// when `table` is empty; dotted keys `table.key = ...` and inline tables
/// `table = { key = ... }` count too); 0 if it is not written. Comments are
/// ignored.
pub fn locate(text: &str, table: &str, key: &str) -> usize {
    let path = if table.is_empty() {
        key.to_string()
    } else {
        format!("{table}.{key}")
    };
    spanned_line(text, &path).unwrap_or(0)
}

/// Like [`locate`], inside the `nth` (0-based) `[[table]]` entry of an array
/// of tables (also an array of inline tables); with an empty `key`, the line
/// of that entry's header.
pub fn locate_nth(text: &str, table: &str, nth: usize, key: &str) -> usize {
    let path = if key.is_empty() {
        format!("{table}[{nth}]")
    } else {
        format!("{table}[{nth}].{key}")
    };
    spanned_line(text, &path).unwrap_or(0)
}

/// Line (1-based) of the value at a dotted `path` (`material.friction`,
/// `grain[2].position`, `grain[2]`) from the spans of toml_edit's parse of
/// the document, so inline tables, dotted keys and arrays of inline tables
/// count (a value starts on its key's line: TOML has no line break between
/// `=` and the value; a `[[table]]` entry starts at its header). `None` when
/// the text does not parse or the path is not written.
fn spanned_line(text: &str, path: &str) -> Option<usize> {
    let doc = toml_edit::ImDocument::parse(text).ok()?;
    let mut item = doc.as_item();
    for seg in path.split('.') {
        let (name, index) = match seg.split_once('[') {
            Some((name, index)) => (name, Some(index.strip_suffix(']')?.parse::<usize>().ok()?)),
            None => (seg, None),
        };
        item = item.get(name)?;
        if let Some(i) = index {
            item = item.get(i)?;
        }
    }
    let start = item.span()?.start.min(text.len());
    Some(text[..start].matches('\n').count() + 1)
}

impl Scene {
    /// Reads and parses a scene file.
    pub fn load(path: &Path) -> Result<Self, SceneError> {
        let text = std::fs::read_to_string(path).map_err(|error| SceneError::Io {
            file: path.display().to_string(),
            error,
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses scene text; `origin` names it in messages.
    pub fn parse(text: &str, origin: &str) -> Result<Self, SceneError> {
        let file: SceneFile = toml::from_str(text).map_err(|e| SceneError::Parse {
            file: origin.into(),
            message: e.to_string(),
        })?;
        let s = Self {
            file,
            path: origin.into(),
            text: text.into(),
        };
        s.check()?;
        Ok(s)
    }

    fn invalid(&self, table: &str, key: &str, message: impl Into<String>) -> SceneError {
        let dotted = if table.is_empty() {
            key.to_string()
        } else {
            format!("{table}.{key}")
        };
        SceneError::Invalid {
            file: self.path.clone(),
            line: locate(&self.text, table, key),
            key: dotted,
            message: message.into(),
        }
    }

    fn grain_error(&self, n: usize, key: &str, message: impl Into<String>) -> SceneError {
        let mut line = locate_nth(&self.text, "grain", n, key);
        if line == 0 {
            line = locate_nth(&self.text, "grain", n, "");
        }
        SceneError::Invalid {
            file: self.path.clone(),
            line,
            key: format!("grain[{n}].{key}"),
            message: message.into(),
        }
    }

    /// Why the centre of explicit grain `n` is not inside the box, if it is
    /// not. The box spans `[0, L_k]` on every axis. As in LAMMPS, a grain
    /// outside the box along a non-periodic axis is an error; along a
    /// periodic axis any coordinate is accepted (the run wraps it into the
    /// box). Behind a wall, the centre must lie strictly in front of the
    /// wall's face: a grain may start overlapping a wall, not inside it.
    fn outside_box(&self, b: &BoxSection, n: usize, g: &GrainEntry) -> Option<String> {
        let dim = self.file.dim as usize;
        let id = g.id.unwrap_or(n as u32);
        for k in 0..dim {
            if b.periodic[k] {
                continue;
            }
            let (x, l) = (g.position[k], b.lengths[k]);
            let axis = ["x", "y", "z"][k];
            for wall in b.walls.iter().filter_map(|w| parse_wall(w, dim)) {
                if wall.axis != k {
                    continue;
                }
                let behind = if wall.min_side { x <= 0.0 } else { x >= l };
                if behind {
                    let (face, side) = if wall.min_side { (0.0, '>') } else { (l, '<') };
                    return Some(format!(
                        "grain {id} (centre {axis} = {x}) is behind or on wall {} at {axis} = {face}; its centre must lie in front of the wall ({axis} {side} {face})",
                        wall.name()
                    ));
                }
            }
            if !(0.0..=l).contains(&x) {
                return Some(format!(
                    "grain {id} (centre {axis} = {x}) is outside the box along non-periodic axis {axis} (0 <= {axis} <= {l}); make the axis periodic or move the grain"
                ));
            }
        }
        None
    }

    /// Maps a setup error to the scene key (and line) that caused it.
    fn setup_error(&self, e: SetupError) -> SceneError {
        let grain_index = |id: u32| {
            self.file
                .grains
                .iter()
                .enumerate()
                .position(|(n, g)| g.id.unwrap_or(n as u32) == id)
        };
        let explicit = self.file.box_.is_some();
        match &e {
            SetupError::WallOnPeriodicAxis { .. } => self.invalid("box", "walls", e.to_string()),
            SetupError::BoxTooSmall { .. } if explicit => {
                self.invalid("box", "lengths", e.to_string())
            }
            SetupError::BoxTooSmall { .. } => self.invalid("cell", "cross_section", e.to_string()),
            SetupError::SamePosition { b, .. } if explicit => match grain_index(*b) {
                Some(n) => self.grain_error(n, "position", e.to_string()),
                None => SceneError::Setup {
                    file: self.path.clone(),
                    error: e,
                },
            },
            SetupError::DuplicateId { id } if explicit => {
                match self.file.grains.iter().rposition(|g| g.id == Some(*id)) {
                    Some(n) => self.grain_error(n, "id", e.to_string()),
                    None => SceneError::Setup {
                        file: self.path.clone(),
                        error: e,
                    },
                }
            }
            _ => SceneError::Setup {
                file: self.path.clone(),
                error: e,
            },
        }
    }

    fn check(&self) -> Result<(), SceneError> {
        let f = &self.file;
        if f.version != SCENE_VERSION {
            return Err(self.invalid(
                "",
                "version",
                format!(
                    "scene version {} is not supported (this build reads version {SCENE_VERSION})",
                    f.version
                ),
            ));
        }
        if f.dim != 2 && f.dim != 3 {
            return Err(self.invalid("", "dim", format!("dim = {} must be 2 or 3", f.dim)));
        }
        match self.contact_models() {
            Err(e) => return Err(self.invalid("contact", e.slot, e.to_string())),
            Ok(m) => {
                if m.tangential == crate::contact::TangentialChoice::None
                    && f.material.friction != 0.0
                {
                    return Err(self.invalid(
                        "contact",
                        "tangential",
                        format!(
                            "tangential = \"none\" is the frictionless law: it needs material.friction = 0 (it is {})",
                            f.material.friction
                        ),
                    ));
                }
            }
        }
        if DampingConvention::from_name(&f.material.damping).is_none() {
            return Err(self.invalid(
                "material",
                "damping",
                format!(
                    "unknown damping convention {:?} (expected paper, tsuji, exact or none)",
                    f.material.damping
                ),
            ));
        }
        self.material().validate().map_err(|e| {
            let crate::material::MaterialError::OutOfRange { key, .. } = &e;
            self.invalid("material", key, e.to_string())
        })?;
        if !(f.time.dt > 0.0 && f.time.dt.is_finite()) {
            return Err(self.invalid("time", "dt", format!("dt = {} must be positive", f.time.dt)));
        }
        if f.output.thermo_every == 0 {
            return Err(self.invalid("output", "thermo_every", "must be at least 1"));
        }
        if !(f.neighbor.skin > 0.0 && f.neighbor.skin <= 1.0) {
            return Err(self.invalid(
                "neighbor",
                "skin",
                format!("skin = {} must be in (0, 1]", f.neighbor.skin),
            ));
        }
        let d = &f.drive;
        for (k, v, ok) in [
            (
                "bottom_velocity",
                d.bottom_velocity,
                d.bottom_velocity.is_finite(),
            ),
            (
                "pressure",
                d.pressure,
                d.pressure >= 0.0 && d.pressure.is_finite(),
            ),
            (
                "servo_damping",
                d.servo_damping,
                d.servo_damping > 0.0 && d.servo_damping.is_finite(),
            ),
            (
                "gravity",
                d.gravity,
                d.gravity >= 0.0 && d.gravity.is_finite(),
            ),
            (
                "gravity_angle_deg",
                d.gravity_angle_deg,
                d.gravity_angle_deg.is_finite(),
            ),
        ] {
            if !ok {
                return Err(self.invalid("drive", k, format!("{k} = {v} is out of range")));
            }
        }
        let dim = f.dim as usize;
        match (&f.box_, &f.cell) {
            (Some(_), Some(_)) => {
                return Err(self.invalid(
                    "cell",
                    "grains",
                    "a scene has either [box] with [[grain]] or [cell], not both",
                ))
            }
            (None, None) => {
                return Err(SceneError::Invalid {
                    file: self.path.clone(),
                    line: 0,
                    key: "box".into(),
                    message: "the scene needs [box] with [[grain]] entries or a generated [cell]"
                        .into(),
                })
            }
            (Some(b), None) => {
                if b.lengths.len() != dim {
                    return Err(self.invalid(
                        "box",
                        "lengths",
                        format!("needs {dim} entries, has {}", b.lengths.len()),
                    ));
                }
                if b.periodic.len() != dim {
                    return Err(self.invalid(
                        "box",
                        "periodic",
                        format!("needs {dim} entries, has {}", b.periodic.len()),
                    ));
                }
                for (k, l) in b.lengths.iter().enumerate() {
                    if !(*l > 0.0 && l.is_finite()) {
                        return Err(self.invalid(
                            "box",
                            "lengths",
                            format!("box length {l} along axis {k} must be positive"),
                        ));
                    }
                }
                for w in &b.walls {
                    if parse_wall(w, dim).is_none() {
                        return Err(self.invalid(
                            "box",
                            "walls",
                            format!("unknown wall {w:?} (expected e.g. \"y-min\")"),
                        ));
                    }
                }
                if f.grains.is_empty() {
                    return Err(self.invalid(
                        "box",
                        "lengths",
                        "[box] needs at least one [[grain]]",
                    ));
                }
                let ang = if dim == 3 { 3 } else { 1 };
                for (n, g) in f.grains.iter().enumerate() {
                    if g.position.len() != dim {
                        return Err(self.grain_error(
                            n,
                            "position",
                            format!("needs {dim} entries"),
                        ));
                    }
                    if !g.velocity.is_empty() && g.velocity.len() != dim {
                        return Err(self.grain_error(
                            n,
                            "velocity",
                            format!("needs {dim} entries"),
                        ));
                    }
                    let w = &g.angular_velocity;
                    let ok = w.is_empty()
                        || w.len() == ang
                        || (dim == 2 && w.len() == 3 && w[0] == 0.0 && w[1] == 0.0);
                    if !ok {
                        return Err(self.grain_error(
                            n,
                            "angular_velocity",
                            format!("needs {ang} entries"),
                        ));
                    }
                    if !(g.diameter > 0.0 && g.diameter.is_finite()) {
                        return Err(self.grain_error(
                            n,
                            "diameter",
                            format!("diameter {} must be positive", g.diameter),
                        ));
                    }
                    if g.position.iter().any(|x| !x.is_finite()) {
                        return Err(self.grain_error(n, "position", "is not finite"));
                    }
                    let cube = g.diameter.powi(3);
                    if !cube.is_finite() {
                        return Err(self.grain_error(
                            n,
                            "diameter",
                            format!("diameter {:e} is too large: its mass overflows", g.diameter),
                        ));
                    }
                    let ke: f64 = g.velocity.iter().map(|v| v * v).sum::<f64>() * cube;
                    if !ke.is_finite() {
                        return Err(self.grain_error(
                            n,
                            "velocity",
                            "is not finite (or its kinetic energy overflows)",
                        ));
                    }
                    if let Some(message) = self.outside_box(b, n, g) {
                        return Err(self.grain_error(n, "position", message));
                    }
                }
            }
            (None, Some(c)) => {
                if !f.grains.is_empty() {
                    return Err(self.invalid(
                        "cell",
                        "grains",
                        "[[grain]] entries need [box], not [cell]",
                    ));
                }
                let want = dim - 1;
                if c.cross_section.len() != want
                    || c.cross_section.iter().any(|l| !(*l > 0.0 && l.is_finite()))
                {
                    return Err(self.invalid(
                        "cell",
                        "cross_section",
                        format!("needs {want} positive entries"),
                    ));
                }
                if c.grains == 0 {
                    return Err(self.invalid("cell", "grains", "must be at least 1"));
                }
                if !(0.0..0.5).contains(&c.polydispersity) {
                    return Err(self.invalid("cell", "polydispersity", "must be in [0, 0.5)"));
                }
                if !(c.plate_thickness >= 1.5 && c.plate_thickness.is_finite()) {
                    return Err(self.invalid(
                        "cell",
                        "plate_thickness",
                        format!(
                            "{} is below 1.5 (plates must be at least 1.5 largest diameters thick)",
                            c.plate_thickness
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// The material.
    pub fn material(&self) -> Material {
        let m = &self.file.material;
        Material {
            restitution: m.restitution,
            damping: DampingConvention::from_name(&m.damping).unwrap_or(DampingConvention::Paper),
            tangential_damping_ratio: m.tangential_damping_ratio,
            friction: m.friction,
            effective_youngs_modulus: m.effective_youngs_modulus,
            poisson_ratio: m.poisson_ratio,
            density: m.density,
            contact: self.contact_models().unwrap_or_default(),
        }
    }

    /// The contact law's sub-models named in `[contact]`.
    pub fn contact_models(&self) -> Result<crate::contact::Models, crate::contact::UnknownModel> {
        let c = &self.file.contact;
        crate::contact::Models::from_names(&c.normal, &c.damping, &c.tangential)
    }

    /// Mean free-grain diameter of the scene (1 for generated cells).
    pub fn mean_diameter(&self) -> f64 {
        if self.file.cell.is_some() || self.file.grains.is_empty() {
            1.0
        } else {
            self.file.grains.iter().map(|g| g.diameter).sum::<f64>() / self.file.grains.len() as f64
        }
    }

    /// Builds the physics-level setup (generating or loading a cached cell).
    pub fn setup<D: Dim>(
        &self,
        cache_dir: Option<&Path>,
        threads: usize,
    ) -> Result<Setup<D>, SceneError> {
        assert_eq!(D::DIM, self.file.dim as usize, "dimension dispatch");
        let f = &self.file;
        let drive = Drive::<D> {
            bottom_velocity: f.drive.bottom_velocity,
            pressure: f.drive.pressure,
            servo_damping: f.drive.servo_damping,
            gravity: gravity_vector::<D>(f.drive.gravity, f.drive.gravity_angle_deg),
        };
        let material = self.material();
        let (box_lengths, periodic, walls, grains) = if let Some(b) = &f.box_ {
            let mut periodic = [false; 3];
            for (k, p) in b.periodic.iter().enumerate() {
                periodic[k] = *p;
            }
            let walls: Vec<Wall> = b
                .walls
                .iter()
                .filter_map(|w| parse_wall(w, D::DIM))
                .collect();
            let grains = f
                .grains
                .iter()
                .enumerate()
                .map(|(n, g)| {
                    let w = &g.angular_velocity;
                    let ang = if D::DIM == 2 && w.len() == 3 {
                        vec![w[2]]
                    } else {
                        w.clone()
                    };
                    GrainInit::<D> {
                        id: g.id.unwrap_or(n as u32),
                        kind: Kind::Free,
                        diameter: g.diameter,
                        position: D::Vector::from_slice(&g.position),
                        velocity: D::Vector::from_slice(&g.velocity),
                        angular_velocity: D::AngVector::from_slice(&ang),
                    }
                })
                .collect();
            (D::Vector::from_slice(&b.lengths), periodic, walls, grains)
        } else {
            let c = f.cell.as_ref().expect("checked");
            let params = CellParams {
                dim: D::DIM,
                cross_section: c.cross_section.clone(),
                grains: c.grains,
                polydispersity: c.polydispersity,
                plate_thickness: c.plate_thickness,
                seed: c.seed,
                pressure: f.drive.pressure,
                effective_youngs_modulus: material.effective_youngs_modulus,
                density: material.density,
                friction: material.friction,
            };
            let cell = packing::cell::<D>(&params, cache_dir, threads).map_err(|message| {
                SceneError::Packing {
                    file: self.path.clone(),
                    message,
                }
            })?;
            (cell.box_lengths, cell.periodic, Vec::new(), cell.grains)
        };
        let setup = Setup {
            material,
            dt: f.time.dt,
            box_lengths,
            periodic,
            walls,
            grains,
            drive,
            skin: f.neighbor.skin,
        };
        setup.validate().map_err(|e| self.setup_error(e))?;
        Ok(setup)
    }
}

/// Parses `"y-min"` style wall names for a `dim`-dimensional box.
pub fn parse_wall(s: &str, dim: usize) -> Option<Wall> {
    let (a, side) = s.split_once('-')?;
    let axis = match a {
        "x" => 0,
        "y" => 1,
        "z" if dim == 3 => 2,
        _ => return None,
    };
    let min_side = match side {
        "min" => true,
        "max" => false,
        _ => return None,
    };
    Some(Wall { axis, min_side })
}

/// Default cache directory for generated cells: `$GRAINFLOW_CACHE`, else
/// `$XDG_CACHE_HOME/grainflow`, else `$HOME/.cache/grainflow`.
pub fn default_cache_dir() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("GRAINFLOW_CACHE") {
        return Some(PathBuf::from(p));
    }
    if let Some(p) = std::env::var_os("XDG_CACHE_HOME") {
        return Some(PathBuf::from(p).join("grainflow"));
    }
    std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache").join("grainflow"))
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = "version = 1\nname = \"t\"\ndim = 3\n[time]\nsteps = 10\n[box]\nlengths = [5.0, 5.0, 5.0]\nperiodic = [false, false, false]\n[[grain]]\nposition = [1.0, 1.0, 1.0]\ndiameter = 1.0\n";

    #[test]
    fn minimal_scene_parses_with_defaults() {
        let s = Scene::parse(MINIMAL, "mem.toml").unwrap();
        assert_eq!(s.material(), Material::default());
        assert_eq!(s.file.time.dt, 0.2);
    }

    #[test]
    fn unknown_key_names_the_key_and_line() {
        let text = MINIMAL.replace("[time]\n", "[time]\nstep = 3\n");
        let e = Scene::parse(&text, "bad.toml").unwrap_err().to_string();
        assert!(
            e.contains("bad.toml") && e.contains("step") && e.contains("line 5"),
            "{e}"
        );
    }

    #[test]
    fn out_of_range_value_names_file_key_and_line() {
        let text = MINIMAL.replace("[time]\n", "[material]\nrestitution = 1.5\n[time]\n");
        let e = Scene::parse(&text, "bad.toml").unwrap_err().to_string();
        assert!(
            e.starts_with("bad.toml:5: key `material.restitution`"),
            "{e}"
        );
    }

    // Regression: a key inside an inline table was reported on line 0.
    #[test]
    fn keys_in_inline_tables_dotted_keys_and_inline_arrays_have_their_line() {
        let text = "version = 1\nmaterial = { restitution = 0.7, friction = -1.0 }\n\
                    time.steps = 3\ngrain = [{ position = [1.0] },\n  { diameter = 2.0 }]\n\
                    [box]\nlengths = [\n  5.0,\n]\n";
        assert_eq!(locate(text, "material", "friction"), 2);
        assert_eq!(locate(text, "time", "steps"), 3);
        assert_eq!(locate_nth(text, "grain", 1, "diameter"), 5);
        assert_eq!(locate_nth(text, "grain", 1, ""), 5);
        assert_eq!(locate(text, "box", "lengths"), 7);
        assert_eq!(locate(text, "box", "walls"), 0);
        let e = Scene::parse(
            &MINIMAL.replace("[time]\n", "material = { friction = -1.0 }\n[time]\n"),
            "inline.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.starts_with("inline.toml:4: key `material.friction`"),
            "{e}"
        );
    }

    #[test]
    fn array_of_tables_entries_keep_their_lines() {
        let text =
            format!("{MINIMAL}[[grain]]\n# second\n\nposition = [2.0, 1.0, 1.0]\ndiameter = 1.0\n");
        assert_eq!(locate_nth(&text, "grain", 0, "position"), 10);
        assert_eq!(locate_nth(&text, "grain", 1, ""), 12);
        assert_eq!(locate_nth(&text, "grain", 1, "position"), 15);
        assert_eq!(locate(&text, "", "dim"), 3);
    }

    // Regression: a negative box length was reported without key and line.
    #[test]
    fn negative_box_length_names_key_and_line() {
        let text = MINIMAL.replace("[5.0, 5.0, 5.0]", "[-5.0, 5.0, 5.0]");
        let e = Scene::parse(&text, "neglen.toml").unwrap_err().to_string();
        assert!(
            e.starts_with("neglen.toml:7: key `box.lengths`: box length -5 along axis 0"),
            "{e}"
        );
    }

    // Regression: a NaN position and an overflowing diameter were both
    // reported as `grain[0].velocity`.
    #[test]
    fn a_bad_grain_value_names_its_own_key() {
        let nan = MINIMAL.replace("position = [1.0, 1.0, 1.0]", "position = [1.0, nan, 1.0]");
        let e = Scene::parse(&nan, "nan.toml").unwrap_err().to_string();
        assert!(
            e.starts_with("nan.toml:10: key `grain[0].position`: is not finite"),
            "{e}"
        );
        let huge = MINIMAL.replace("diameter = 1.0", "diameter = 1e300");
        let e = Scene::parse(&huge, "huge.toml").unwrap_err().to_string();
        assert!(
            e.starts_with("huge.toml:11: key `grain[0].diameter`: diameter 1e300 is too large"),
            "{e}"
        );
        let fast = MINIMAL.replace(
            "diameter = 1.0",
            "diameter = 1.0\nvelocity = [1e200, 0.0, 0.0]",
        );
        let e = Scene::parse(&fast, "fast.toml").unwrap_err().to_string();
        assert!(
            e.starts_with("fast.toml:12: key `grain[0].velocity`: is not finite (or its kinetic energy overflows)"),
            "{e}"
        );
    }

    // Regression: grains behind a wall or outside a non-periodic box were accepted.
    #[test]
    fn grains_outside_the_box_are_refused_on_non_periodic_axes_only() {
        let wall = MINIMAL.replace(
            "periodic = [false, false, false]\n",
            "periodic = [false, false, false]\nwalls = [\"x-min\"]\n",
        );
        let behind = wall.replace("position = [1.0, 1.0, 1.0]", "position = [-3.0, 1.0, 1.0]");
        let e = Scene::parse(&behind, "wall.toml").unwrap_err().to_string();
        assert!(
            e.starts_with("wall.toml:11: key `grain[0].position`: grain 0 (centre x = -3) is behind or on wall x-min"),
            "{e}"
        );
        let outside = MINIMAL.replace("position = [1.0, 1.0, 1.0]", "position = [30.0, 1.0, 1.0]");
        let e = Scene::parse(&outside, "out.toml").unwrap_err().to_string();
        assert!(
            e.starts_with("out.toml:10: key `grain[0].position`: grain 0 (centre x = 30)")
                && e.contains("non-periodic axis x"),
            "{e}"
        );
        let max = outside.replace("[30.0, 1.0, 1.0]", "[1.0, 1.0, 5.5]");
        let e = Scene::parse(&max, "z.toml").unwrap_err().to_string();
        assert!(e.contains("axis z"), "{e}");
        // Periodic axes wrap: any coordinate is accepted.
        let periodic = outside.replace("[false, false, false]", "[true, false, false]");
        Scene::parse(&periodic, "p.toml").unwrap();
        // Overlapping a wall (centre in front of its face) is accepted.
        let touching = wall.replace("position = [1.0, 1.0, 1.0]", "position = [0.2, 1.0, 1.0]");
        Scene::parse(&touching, "touch.toml").unwrap();
    }

    #[test]
    fn wrong_version_is_refused() {
        let text = MINIMAL.replace("version = 1", "version = 2");
        let e = Scene::parse(&text, "v.toml").unwrap_err().to_string();
        assert!(e.contains("version 2") && e.contains(":1:"), "{e}");
    }
}
