//! Learner environments that differ from the demonstrator's (paper §V-E; facts in
//! `../shared/spec/soil-lineage.md` §2): heavier fingers, fingers removed, another object, and
//! the lineage's friction / object knobs. A variant is configuration (`env.*` keys), applied to
//! the fetched base MJCF in memory: the object by an edit of the task's XML text compiled
//! through MuJoCo's VFS, everything else by run-time edits of the compiled model, as the
//! lineage does. Nothing is written beside the assets.

use crate::tasks::TaskId;
use serde::{Deserialize, Serialize};
use soil_mujoco::{ffi, MjError, Model, ObjKind};
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// The five fingers in the mask's order (soil-lineage §2): thumb, index, middle, ring, little.
pub const FINGERS: [&str; 5] = ["thumb", "index", "middle", "ring", "little"];

/// Each finger's bodies (ADROIT's `adroit_model.xml`), in mask order: 22 bodies in all.
pub const FINGER_BODIES: [&[&str]; 5] = [
    &["thbase", "thproximal", "thhub", "thmiddle", "thdistal"],
    &["ffknuckle", "ffproximal", "ffmiddle", "ffdistal"],
    &["mfknuckle", "mfproximal", "mfmiddle", "mfdistal"],
    &["rfknuckle", "rfproximal", "rfmiddle", "rfdistal"],
    &[
        "lfmetacarpal",
        "lfknuckle",
        "lfproximal",
        "lfmiddle",
        "lfdistal",
    ],
];

/// The ball's half-size; the box's half-size is the same (soil-lineage §2).
pub const BALL_RADIUS: f64 = 0.035;
/// The banana's mesh scale in the lineage.
pub const BANANA_SCALE: f64 = 1.25;
/// Where the banana mesh is looked for: `$SOIL_OBJECTS`, else `../shared/data/objects`.
pub const OBJECTS_ENV_VAR: &str = "SOIL_OBJECTS";

#[derive(Debug, thiserror::Error)]
pub enum VariantError {
    #[error("env.{key} = {value}: {reason}")]
    Invalid {
        key: &'static str,
        value: String,
        reason: String,
    },
    #[error("env.{key} does not apply to {task}: {reason}")]
    NotApplicable {
        key: &'static str,
        task: TaskId,
        reason: &'static str,
    },
    #[error("env.object = {object}: mesh file {path} not found{hint}")]
    MeshMissing {
        object: String,
        path: String,
        hint: String,
    },
    #[error("reading {path}: {message}")]
    Xml { path: String, message: String },
    #[error(transparent)]
    Mujoco(#[from] MjError),
}

/// Which fingers the hand keeps: five bits, thumb first, 1 = kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "MaskText", into = "String")]
pub struct FingerMask(pub [bool; 5]);

/// `fingers = "10011"`, or unquoted `--set env.fingers=10011`, which TOML reads as a number.
#[derive(Deserialize)]
#[serde(untagged)]
enum MaskText {
    Text(String),
    Number(u64),
}

impl TryFrom<MaskText> for FingerMask {
    type Error = String;
    fn try_from(t: MaskText) -> Result<Self, String> {
        match t {
            MaskText::Text(s) => s.parse(),
            MaskText::Number(n) => n.to_string().parse(),
        }
    }
}

impl FingerMask {
    pub const ALL: FingerMask = FingerMask([true; 5]);

    pub fn kept(&self, finger: usize) -> bool {
        self.0[finger]
    }
}

impl Default for FingerMask {
    fn default() -> Self {
        FingerMask::ALL
    }
}

impl FromStr for FingerMask {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bits: Vec<char> = s.chars().collect();
        if bits.len() != 5 || bits.iter().any(|c| *c != '0' && *c != '1') {
            return Err(format!(
                "expected five 0/1 digits ({}; 1 = kept), e.g. \"10011\"",
                FINGERS.join(", ")
            ));
        }
        let mut m = [false; 5];
        for (k, c) in bits.iter().enumerate() {
            m[k] = *c == '1';
        }
        Ok(FingerMask(m))
    }
}

impl fmt::Display for FingerMask {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for b in self.0 {
            f.write_str(if b { "1" } else { "0" })?;
        }
        Ok(())
    }
}

impl From<FingerMask> for String {
    fn from(m: FingerMask) -> String {
        m.to_string()
    }
}

/// The object relocate's hand moves: `ball` (the task's own), `box`, `banana` or
/// `mesh:<STL or OBJ file>`.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum ObjectShape {
    #[default]
    Ball,
    Box,
    Banana,
    Mesh(PathBuf),
}

impl FromStr for ObjectShape {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "ball" => Ok(ObjectShape::Ball),
            "box" => Ok(ObjectShape::Box),
            "banana" => Ok(ObjectShape::Banana),
            _ => match s.strip_prefix("mesh:") {
                Some(p) if !p.is_empty() => Ok(ObjectShape::Mesh(PathBuf::from(p))),
                _ => Err("expected ball, box, banana or mesh:<path to an STL or OBJ file>".into()),
            },
        }
    }
}

impl fmt::Display for ObjectShape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ObjectShape::Ball => f.write_str("ball"),
            ObjectShape::Box => f.write_str("box"),
            ObjectShape::Banana => f.write_str("banana"),
            ObjectShape::Mesh(p) => write!(f, "mesh:{}", p.display()),
        }
    }
}

impl TryFrom<String> for ObjectShape {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        s.parse()
    }
}

impl From<ObjectShape> for String {
    fn from(o: ObjectShape) -> String {
        o.to_string()
    }
}

/// The `env.*` keys of a run. Every field at its default is the task as the spec defines it,
/// and is left out of a saved config, so configs from before variants existed are unchanged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnvVariant {
    /// The 22 finger bodies' mass × this (inertia unchanged, as in the lineage).
    #[serde(skip_serializing_if = "is_one")]
    pub finger_mass_scale: f64,
    /// Fingers kept; a removed finger's geoms turn invisible and collide with nothing but the
    /// model's explicit contact pairs. Joints, actuators and sensors stay.
    #[serde(skip_serializing_if = "is_all")]
    pub fingers: FingerMask,
    /// relocate only.
    #[serde(skip_serializing_if = "is_ball")]
    pub object: ObjectShape,
    /// A mesh object's scale (banana: 1.25; a mesh file: 1); meshes only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub object_scale: Option<f64>,
    /// The object's size × this (radius, half-sizes or mesh scale); relocate only.
    #[serde(skip_serializing_if = "is_one")]
    pub object_size_scale: f64,
    /// The object's mass and inertia × this; relocate only.
    #[serde(skip_serializing_if = "is_one")]
    pub object_mass_scale: f64,
    /// Every geom's friction coefficients × this (a contact takes the larger of its two geoms').
    #[serde(skip_serializing_if = "is_one")]
    pub friction_scale: f64,
}

fn is_one(x: &f64) -> bool {
    *x == 1.0
}
fn is_all(m: &FingerMask) -> bool {
    *m == FingerMask::ALL
}
fn is_ball(o: &ObjectShape) -> bool {
    *o == ObjectShape::Ball
}

impl Default for EnvVariant {
    fn default() -> Self {
        EnvVariant {
            finger_mass_scale: 1.0,
            fingers: FingerMask::ALL,
            object: ObjectShape::Ball,
            object_scale: None,
            object_size_scale: 1.0,
            object_mass_scale: 1.0,
            friction_scale: 1.0,
        }
    }
}

impl EnvVariant {
    pub fn is_default(&self) -> bool {
        *self == EnvVariant::default()
    }

    /// A short human name: `standard`, or the changed keys, e.g. `fingers=10001,object=box`.
    pub fn label(&self) -> String {
        let mut parts = Vec::new();
        let d = EnvVariant::default();
        if self.finger_mass_scale != d.finger_mass_scale {
            parts.push(format!("finger_mass_scale={}", self.finger_mass_scale));
        }
        if self.fingers != d.fingers {
            parts.push(format!("fingers={}", self.fingers));
        }
        if self.object != d.object {
            parts.push(format!("object={}", self.object));
        }
        if let Some(s) = self.object_scale {
            parts.push(format!("object_scale={s}"));
        }
        for (k, v, dv) in [
            (
                "object_size_scale",
                self.object_size_scale,
                d.object_size_scale,
            ),
            (
                "object_mass_scale",
                self.object_mass_scale,
                d.object_mass_scale,
            ),
            ("friction_scale", self.friction_scale, d.friction_scale),
        ] {
            if v != dv {
                parts.push(format!("{k}={v}"));
            }
        }
        if parts.is_empty() {
            "standard".into()
        } else {
            parts.join(",")
        }
    }

    /// Refuses values out of range and keys that cannot apply to `task`, naming both.
    pub fn check(&self, task: TaskId) -> Result<(), VariantError> {
        for (key, v) in [
            ("finger_mass_scale", self.finger_mass_scale),
            ("object_size_scale", self.object_size_scale),
            ("object_mass_scale", self.object_mass_scale),
            ("friction_scale", self.friction_scale),
            ("object_scale", self.object_scale.unwrap_or(1.0)),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(VariantError::Invalid {
                    key,
                    value: v.to_string(),
                    reason: "must be a positive, finite factor".into(),
                });
            }
        }
        if task != TaskId::Relocate {
            let reason = "only relocate's ball can be exchanged or resized";
            let d = EnvVariant::default();
            let object_keys = [
                ("object", self.object != d.object),
                ("object_scale", self.object_scale.is_some()),
                ("object_size_scale", self.object_size_scale != 1.0),
                ("object_mass_scale", self.object_mass_scale != 1.0),
            ];
            if let Some((key, _)) = object_keys.iter().find(|(_, set)| *set) {
                return Err(VariantError::NotApplicable { key, task, reason });
            }
        }
        if let Some(scale) = self
            .object_scale
            .filter(|_| !matches!(self.object, ObjectShape::Banana | ObjectShape::Mesh(_)))
        {
            return Err(VariantError::Invalid {
                key: "object_scale",
                value: format!("{scale}"),
                reason: format!(
                    "scales a mesh object (banana or mesh:<file>), not the {}; env.object_size_scale resizes any object",
                    self.object
                ),
            });
        }
        Ok(())
    }

    /// Loads task `task`'s model from `assets` with this variant applied.
    pub fn load(&self, task: TaskId, assets: &Path) -> Result<Model, VariantError> {
        self.check(task)?;
        let path = assets.join(task.xml_file());
        let mut model = if self.object == ObjectShape::Ball && self.object_size_scale == 1.0 {
            Model::from_xml_path(&path)?
        } else {
            let xml = std::fs::read_to_string(&path).map_err(|e| VariantError::Xml {
                path: path.display().to_string(),
                message: e.to_string(),
            })?;
            let edited = self.edit_object_xml(&xml, &path)?;
            Model::from_xml_str(&edited, assets).map_err(|e| match e {
                MjError::Load { message, .. } => MjError::Load {
                    path: format!("{} with env.object = {}", path.display(), self.object),
                    message,
                },
                e => e,
            })?
        };
        self.apply_runtime(&mut model)?;
        Ok(model)
    }

    /// The run-time edits (soil-lineage §2): masses, masks, friction, the object's mass.
    fn apply_runtime(&self, m: &mut Model) -> Result<(), VariantError> {
        if self.finger_mass_scale != 1.0 {
            for name in FINGER_BODIES.iter().flat_map(|b| b.iter()) {
                let b = m.id(ObjKind::Body, name)?;
                m.body_mass_mut()[b] *= self.finger_mass_scale;
            }
        }
        for (finger, bodies) in FINGER_BODIES.iter().enumerate() {
            if self.fingers.kept(finger) {
                continue;
            }
            for name in *bodies {
                let b = m.id(ObjKind::Body, name)?;
                let (adr, num) = (m.body_geomadr()[b] as usize, m.body_geomnum()[b] as usize);
                for g in adr..adr + num {
                    // The lineage's rgba="0 0 0 0" contype="0" condim="1"; conaffinity too, so
                    // that nothing can reach the geom from the other side either.
                    m.geom_contype_mut()[g] = 0;
                    m.geom_conaffinity_mut()[g] = 0;
                    m.geom_condim_mut()[g] = 1;
                    m.geom_rgba_mut()[4 * g..4 * g + 4].fill(0.0);
                    // A material's colour would otherwise be drawn.
                    m.geom_matid_mut()[g] = -1;
                }
            }
        }
        if self.friction_scale != 1.0 {
            for f in m.geom_friction_mut() {
                *f *= self.friction_scale;
            }
        }
        // `check` has refused this key on tasks without relocate's Object.
        if self.object_mass_scale != 1.0 {
            let b = m.id(ObjKind::Body, "Object")?;
            m.body_mass_mut()[b] *= self.object_mass_scale;
            for i in &mut m.body_inertia_mut()[3 * b..3 * b + 3] {
                *i *= self.object_mass_scale;
            }
        }
        Ok(())
    }

    /// relocate's `Object` body with another geom: the ball's body, joints and inertial kept
    /// (soil-lineage §2); the box rests on the table as the ball does, a mesh at z = 0 in its
    /// own coordinates.
    fn edit_object_xml(&self, xml: &str, path: &Path) -> Result<String, VariantError> {
        let err = |message: String| VariantError::Xml {
            path: path.display().to_string(),
            message,
        };
        let doc = roxmltree::Document::parse(xml).map_err(|e| err(e.to_string()))?;
        let body = doc
            .descendants()
            .find(|n| n.has_tag_name("body") && n.attribute("name") == Some("Object"))
            .ok_or_else(|| err("no body named Object".into()))?;
        let geom = body
            .children()
            .find(|n| n.has_tag_name("geom"))
            .ok_or_else(|| err("the Object body has no geom".into()))?;
        let k = self.object_size_scale;
        // The ball's geom keeps its other attributes (condim, material); these change.
        let h = (BALL_RADIUS * k).to_string();
        let (geom_attrs, z, asset): (Vec<(&str, Option<String>)>, f64, _) = match &self.object {
            ObjectShape::Ball => (vec![("size", Some(h))], BALL_RADIUS * k, None),
            ObjectShape::Box => (
                vec![
                    ("name", Some("object".into())),
                    ("type", Some("box".into())),
                    ("size", Some(format!("{h} {h} {h}"))),
                ],
                BALL_RADIUS * k,
                None,
            ),
            ObjectShape::Banana | ObjectShape::Mesh(_) => {
                let file = self.mesh_file()?;
                let s = self.object_scale.unwrap_or(match self.object {
                    ObjectShape::Banana => BANANA_SCALE,
                    _ => 1.0,
                }) * k;
                (
                    vec![
                        ("name", Some("object".into())),
                        ("type", Some("mesh".into())),
                        ("mesh", Some("soil_object".into())),
                        ("size", None),
                    ],
                    0.0,
                    Some(format!(
                        r#"<asset><mesh name="soil_object" file="{}" scale="{s} {s} {s}" /></asset>"#,
                        xml_escape(&file.display().to_string())
                    )),
                )
            }
        };
        let geom_xml = rewrite_tag(geom, &geom_attrs) + " />";
        // The body keeps everything but its height.
        let pos = body.attribute("pos").unwrap_or("0 0 0");
        let mut p: Vec<String> = pos.split_whitespace().map(str::to_string).collect();
        if p.len() != 3 {
            return Err(err(format!(
                "the Object body's pos {pos:?} is not three numbers"
            )));
        }
        p[2] = z.to_string();
        let open_tag = rewrite_tag(body, &[("pos", Some(p.join(" ")))]) + ">";
        // Splice by the parser's byte ranges: the rest of the file stays byte for byte.
        let start_tag_end =
            open_tag_end(xml, body).ok_or_else(|| err("unterminated Object tag".into()))?;
        let root = doc.root_element();
        let root_open_end =
            open_tag_end(xml, root).ok_or_else(|| err("unterminated root tag".into()))?;
        let mut out = String::with_capacity(xml.len() + 512);
        out.push_str(&xml[..root_open_end]);
        if let Some(a) = asset {
            out.push_str(&a);
        }
        out.push_str(&xml[root_open_end..body.range().start]);
        out.push_str(&open_tag);
        out.push_str(&xml[start_tag_end..geom.range().start]);
        out.push_str(&geom_xml);
        out.push_str(&xml[geom.range().end..]);
        Ok(out)
    }

    /// The mesh file of a mesh object, absolute and present.
    fn mesh_file(&self) -> Result<PathBuf, VariantError> {
        let (file, hint) = match &self.object {
            ObjectShape::Banana => {
                // As the hand_dapg data: the variable, else ../shared beside the working
                // directory, else beside this checkout.
                let dir = std::env::var_os(OBJECTS_ENV_VAR)
                    .map(PathBuf::from)
                    .unwrap_or_else(|| {
                        [
                            PathBuf::from("../shared/data/objects"),
                            PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                                .join("../../shared/data/objects"),
                        ]
                        .into_iter()
                        .find(|d| d.is_dir())
                        .unwrap_or_else(|| PathBuf::from("../shared/data/objects"))
                    });
                (
                    dir.join("banana.stl"),
                    format!(
                        "; the banana is YCB's 011_banana: point {OBJECTS_ENV_VAR} at a folder holding banana.stl, or use env.object = \"mesh:<file>\""
                    ),
                )
            }
            ObjectShape::Mesh(p) => (p.clone(), String::new()),
            _ => unreachable!("mesh_file of a primitive object"),
        };
        std::path::absolute(&file)
            .ok()
            .filter(|p| p.is_file())
            .ok_or_else(|| VariantError::MeshMissing {
                object: self.object.to_string(),
                path: file.display().to_string(),
                hint,
            })
    }
}

/// The byte just past `node`'s opening tag (attribute values never hold a raw `>` in these
/// assets).
fn open_tag_end(xml: &str, node: roxmltree::Node) -> Option<usize> {
    let start = node.range().start;
    xml[start..].find('>').map(|i| start + i + 1)
}

/// `node`'s opening tag, unterminated, with its attributes in order: each of `changes`
/// replaces (or, absent, appends) an attribute, or with `None` drops it.
fn rewrite_tag(node: roxmltree::Node, changes: &[(&str, Option<String>)]) -> String {
    let mut tag = format!("<{}", node.tag_name().name());
    let changed = |name: &str| changes.iter().find(|(k, _)| *k == name);
    for a in node.attributes() {
        let value = match changed(a.name()) {
            Some((_, v)) => v.clone(),
            None => Some(a.value().to_string()),
        };
        if let Some(v) = value {
            tag.push_str(&format!(r#" {}="{}""#, a.name(), xml_escape(&v)));
        }
    }
    for (k, v) in changes {
        if let (None, Some(v)) = (node.attribute(*k), v) {
            tag.push_str(&format!(r#" {k}="{}""#, xml_escape(v)));
        }
    }
    tag
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('"', "&quot;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// MuJoCo's geom type codes, for the checks on a compiled model.
pub mod geom_type {
    use super::ffi;
    pub const SPHERE: i32 = ffi::mjtGeom__mjGEOM_SPHERE as i32;
    pub const BOX: i32 = ffi::mjtGeom__mjGEOM_BOX as i32;
    pub const MESH: i32 = ffi::mjtGeom__mjGEOM_MESH as i32;
}

impl EnvVariant {
    /// From `key=value` assignments (the `env.` prefix optional; values in TOML syntax, bare
    /// words taken as strings), as `soil-actor --env` and the commands' `--set env.…` take them.
    pub fn from_assignments<S: AsRef<str>>(items: &[S]) -> Result<EnvVariant, String> {
        let mut table = toml::Table::new();
        for item in items {
            let item = item.as_ref();
            let (k, v) = item
                .split_once('=')
                .ok_or_else(|| format!("{item}: expected key=value"))?;
            let k = k.trim();
            let k = k.strip_prefix("env.").unwrap_or(k);
            let v = v.trim();
            let value = format!("v = {v}")
                .parse::<toml::Table>()
                .ok()
                .and_then(|mut t| t.remove("v"))
                .unwrap_or_else(|| toml::Value::String(v.to_string()));
            table.insert(k.to_string(), value);
        }
        toml::Value::Table(table)
            .try_into()
            .map_err(|e: toml::de::Error| format!("env: {}", e.message()))
    }

    /// The changed keys as `key=value` assignments, sorted by key
    /// ([`EnvVariant::from_assignments`] reads them).
    pub fn to_assignments(&self) -> Vec<String> {
        let table = toml::Table::try_from(self).expect("a variant serializes");
        table.iter().map(|(k, v)| format!("{k}={v}")).collect()
    }

    /// The form the actor's `Hello` carries: [`EnvVariant::to_assignments`] joined by `,`.
    pub fn canonical(&self) -> String {
        self.to_assignments().join(",")
    }
}
