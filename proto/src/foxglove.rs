//! Foxglove's well-known JSON messages (`foxglove.FrameTransforms`, `foxglove.SceneUpdate`,
//! `foxglove.Log`) and how a [`RobotState`] and an event become them, so that a session file
//! renders in Foxglove's 3D and Log panels without any configuration.
//!
//! The types follow Foxglove's published message definitions field for field (the JSON Schema
//! flavour, where times are `{"sec", "nsec"}` objects and enums are integers); their schemas
//! are generated from the types like the `msmr.*` ones, with every subschema inlined and each
//! schema titled with Foxglove's name, which is what Foxglove matches on.
//!
//! Frames: the fixed frame is [`WORLD_FRAME`] (the contract's world frame, z out of the hull
//! surface); module `i` of robot `r` is frame `r/module_i`, its centre with x along its
//! heading. Every state becomes one `FrameTransforms` (one transform per module); about once a
//! second ([`SCENE_PERIOD_NS`]) a `SceneUpdate` draws each module as a box locked to its frame
//! and adds the newest piece of the front (blue) and rear (red) paths, as in the paper's
//! figures. Path pieces are separate entities that stay, so each update carries only the points
//! since the previous one.

use std::borrow::Cow;
use std::sync::OnceLock;

use schemars::JsonSchema;
use schemars::generate::SchemaSettings;
use serde::Serialize;

use crate::RobotState;
use crate::keys::RobotId;

/// Schema name of [`FrameTransforms`].
pub const FRAME_TRANSFORMS: &str = "foxglove.FrameTransforms";
/// Schema name of [`SceneUpdate`].
pub const SCENE_UPDATE: &str = "foxglove.SceneUpdate";
/// Schema name of [`Log`].
pub const LOG: &str = "foxglove.Log";
/// The fixed frame every module's transform starts from.
pub const WORLD_FRAME: &str = "world";
/// Least log time between two scene updates, ns (1 s: the boxes follow the transforms on their
/// own, so the scene only needs refreshing for a viewer that seeks, and for the path).
pub const SCENE_PERIOD_NS: u64 = 1_000_000_000;
/// Least distance between two stored path points, m (1 cm: finer adds bytes, not detail).
pub const PATH_STEP_M: f64 = 0.01;

/// A time, as Foxglove's JSON messages carry it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, JsonSchema)]
#[schemars(title = "time")]
pub struct Time {
    /// Whole seconds since the Unix epoch.
    pub sec: u32,
    /// Nanoseconds past `sec`, 0 to 999 999 999.
    #[schemars(range(max = 999_999_999))]
    pub nsec: u32,
}

impl Time {
    /// `stamp_ns` (ns since the Unix epoch) split into seconds and nanoseconds. Seconds saturate
    /// at `u32::MAX` (the year 2106).
    pub fn from_ns(stamp_ns: u64) -> Self {
        Self {
            sec: u32::try_from(stamp_ns / 1_000_000_000).unwrap_or(u32::MAX),
            // Below 10^9, so it fits.
            nsec: (stamp_ns % 1_000_000_000) as u32,
        }
    }
}

/// A signed span of time; zero is "forever" for an entity's lifetime.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, JsonSchema)]
#[schemars(title = "duration")]
pub struct Duration {
    /// Whole seconds.
    pub sec: i32,
    /// Nanoseconds past `sec`, 0 to 999 999 999.
    #[schemars(range(max = 999_999_999))]
    pub nsec: u32,
}

/// A vector in 3D space, m (or a scale factor).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, JsonSchema)]
#[schemars(title = "foxglove.Vector3")]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// A point in 3D space, m.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, JsonSchema)]
#[schemars(title = "foxglove.Point3")]
pub struct Point3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// A rotation as a unit quaternion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
#[schemars(title = "foxglove.Quaternion")]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

impl Quaternion {
    /// No rotation.
    pub const IDENTITY: Self = Self {
        x: 0.0,
        y: 0.0,
        z: 0.0,
        w: 1.0,
    };

    /// A rotation by `theta` rad about +z (counter-clockwise seen from above the surface).
    pub fn from_yaw(theta: f64) -> Self {
        let (sin, cos) = (theta / 2.0).sin_cos();
        Self {
            x: 0.0,
            y: 0.0,
            z: sin,
            w: cos,
        }
    }
}

impl Default for Quaternion {
    fn default() -> Self {
        Self::IDENTITY
    }
}

/// A position and an orientation.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, JsonSchema)]
#[schemars(title = "foxglove.Pose")]
pub struct Pose {
    /// Position, m.
    pub position: Vector3,
    /// Orientation.
    pub orientation: Quaternion,
}

/// A colour, each channel 0 to 1.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, JsonSchema)]
#[schemars(title = "foxglove.Color")]
pub struct Color {
    /// Red.
    pub r: f64,
    /// Green.
    pub g: f64,
    /// Blue.
    pub b: f64,
    /// Alpha (opacity).
    pub a: f64,
}

/// A transform from a parent frame to a child frame.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[schemars(title = "foxglove.FrameTransform")]
pub struct FrameTransform<'a> {
    /// When the transform held.
    pub timestamp: Time,
    /// The parent frame.
    pub parent_frame_id: Cow<'a, str>,
    /// The child frame.
    pub child_frame_id: Cow<'a, str>,
    /// Translation of the child's origin in the parent frame, m.
    pub translation: Vector3,
    /// Rotation from the parent frame to the child frame.
    pub rotation: Quaternion,
}

/// `foxglove.FrameTransforms`: several transforms at once.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[schemars(title = "foxglove.FrameTransforms")]
pub struct FrameTransforms<'a> {
    /// The transforms.
    pub transforms: Vec<FrameTransform<'a>>,
}

/// An arrow from `pose.position` along the pose's +x.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[schemars(title = "foxglove.ArrowPrimitive")]
pub struct ArrowPrimitive {
    /// Tail position and direction.
    pub pose: Pose,
    /// Shaft length, m.
    pub shaft_length: f64,
    /// Shaft diameter, m.
    pub shaft_diameter: f64,
    /// Head length, m.
    pub head_length: f64,
    /// Head diameter, m.
    pub head_diameter: f64,
    /// Colour.
    pub color: Color,
}

/// A box centred on `pose`.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[schemars(title = "foxglove.CubePrimitive")]
pub struct CubePrimitive {
    /// Centre and orientation.
    pub pose: Pose,
    /// Size along each axis, m.
    pub size: Vector3,
    /// Colour.
    pub color: Color,
}

/// A sphere or ellipsoid centred on `pose`.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[schemars(title = "foxglove.SpherePrimitive")]
pub struct SpherePrimitive {
    /// Centre and orientation.
    pub pose: Pose,
    /// Diameter along each axis, m.
    pub size: Vector3,
    /// Colour.
    pub color: Color,
}

/// A cylinder or truncated cone along the pose's z.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[schemars(title = "foxglove.CylinderPrimitive")]
pub struct CylinderPrimitive {
    /// Centre and orientation.
    pub pose: Pose,
    /// Size of the bounding box, m.
    pub size: Vector3,
    /// Bottom face diameter over the box's, 0 to 1.
    pub bottom_scale: f64,
    /// Top face diameter over the box's, 0 to 1.
    pub top_scale: f64,
    /// Colour.
    pub color: Color,
}

/// How a [`LinePrimitive`] joins its points: 0 strip, 1 loop, 2 list of segments.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(into = "u8")]
pub enum LineType {
    /// `0`: 0-1, 1-2, ..., (n-1)-n.
    LineStrip,
    /// `1`: a strip closed back to the first point.
    LineLoop,
    /// `2`: separate segments 0-1, 2-3, ...
    LineList,
}

impl From<LineType> for u8 {
    fn from(kind: LineType) -> Self {
        match kind {
            LineType::LineStrip => 0,
            LineType::LineLoop => 1,
            LineType::LineList => 2,
        }
    }
}

impl JsonSchema for LineType {
    fn schema_name() -> Cow<'static, str> {
        Cow::Borrowed("foxglove.LineType")
    }

    fn inline_schema() -> bool {
        true
    }

    fn json_schema(_generator: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "title": "foxglove.LineType",
            "description": "How the points are joined",
            "oneOf": [
                {"title": "LINE_STRIP", "const": 0, "description": "0-1, 1-2, ..., (n-1)-n"},
                {"title": "LINE_LOOP", "const": 1, "description": "0-1, ..., (n-1)-n, n-0"},
                {"title": "LINE_LIST", "const": 2, "description": "0-1, 2-3, 4-5, ..."},
            ],
        })
    }
}

/// Points joined by lines.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[schemars(title = "foxglove.LinePrimitive")]
pub struct LinePrimitive {
    /// How the points are joined.
    #[serde(rename = "type")]
    pub line_type: LineType,
    /// Origin of the points in the entity's frame.
    pub pose: Pose,
    /// Line thickness, m (or pixels when `scale_invariant`).
    pub thickness: f64,
    /// Whether `thickness` is in screen pixels.
    pub scale_invariant: bool,
    /// The points, m.
    pub points: Vec<Point3>,
    /// Colour of the whole line (used when `colors` is empty).
    pub color: Color,
    /// One colour per point, or empty.
    pub colors: Vec<Color>,
    /// Indices into `points`, or empty for all points in order.
    pub indices: Vec<u32>,
}

/// Triangles, as triples of points.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[schemars(title = "foxglove.TriangleListPrimitive")]
pub struct TriangleListPrimitive {
    /// Origin of the points in the entity's frame.
    pub pose: Pose,
    /// Vertices, m, taken three at a time.
    pub points: Vec<Point3>,
    /// Colour of the whole shape (used when `colors` is empty).
    pub color: Color,
    /// One colour per point, or empty.
    pub colors: Vec<Color>,
    /// Indices into `points`, or empty for all points in order.
    pub indices: Vec<u32>,
}

/// Text at a position.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[schemars(title = "foxglove.TextPrimitive")]
pub struct TextPrimitive {
    /// Position (and orientation unless `billboard`).
    pub pose: Pose,
    /// Whether the text always faces the camera.
    pub billboard: bool,
    /// Height of a line of text, m (or pixels when `scale_invariant`).
    pub font_size: f64,
    /// Whether `font_size` is in screen pixels.
    pub scale_invariant: bool,
    /// Colour.
    pub color: Color,
    /// The text.
    pub text: String,
}

/// A 3D model from a URL or embedded data.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[schemars(title = "foxglove.ModelPrimitive")]
pub struct ModelPrimitive {
    /// Origin of the model in the entity's frame.
    pub pose: Pose,
    /// Scale along each axis.
    pub scale: Vector3,
    /// Colour used when `override_color`.
    pub color: Color,
    /// Whether `color` replaces the model's materials.
    pub override_color: bool,
    /// Where the model file is.
    pub url: String,
    /// Media type of `data`, e.g. `model/gltf-binary`.
    pub media_type: String,
    /// The embedded model, base64.
    #[schemars(extend("contentEncoding" = "base64"))]
    pub data: String,
}

/// A key and its value.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[schemars(title = "foxglove.KeyValuePair")]
pub struct KeyValuePair {
    /// Key.
    pub key: String,
    /// Value.
    pub value: String,
}

/// Something drawn in the 3D scene: primitives sharing a frame.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[schemars(title = "foxglove.SceneEntity")]
pub struct SceneEntity {
    /// When it was made.
    pub timestamp: Time,
    /// Its frame.
    pub frame_id: String,
    /// Its id; an entity replaces any earlier one with the same id on the same topic.
    pub id: String,
    /// How long it stays after `timestamp`; zero for until replaced.
    pub lifetime: Duration,
    /// Whether it follows `frame_id` as the frame moves (true) or stays where it was drawn.
    pub frame_locked: bool,
    /// Free key-value pairs.
    pub metadata: Vec<KeyValuePair>,
    /// Arrows.
    pub arrows: Vec<ArrowPrimitive>,
    /// Boxes.
    pub cubes: Vec<CubePrimitive>,
    /// Spheres.
    pub spheres: Vec<SpherePrimitive>,
    /// Cylinders.
    pub cylinders: Vec<CylinderPrimitive>,
    /// Lines.
    pub lines: Vec<LinePrimitive>,
    /// Triangles.
    pub triangles: Vec<TriangleListPrimitive>,
    /// Texts.
    pub texts: Vec<TextPrimitive>,
    /// Models.
    pub models: Vec<ModelPrimitive>,
}

impl SceneEntity {
    /// An entity with no primitives yet.
    pub fn new(timestamp: Time, frame_id: String, id: String, frame_locked: bool) -> Self {
        Self {
            timestamp,
            frame_id,
            id,
            lifetime: Duration::default(),
            frame_locked,
            metadata: Vec::new(),
            arrows: Vec::new(),
            cubes: Vec::new(),
            spheres: Vec::new(),
            cylinders: Vec::new(),
            lines: Vec::new(),
            triangles: Vec::new(),
            texts: Vec::new(),
            models: Vec::new(),
        }
    }
}

/// A request to remove entities: `type` 0 removes the entity `id`, 1 removes all of them.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[schemars(title = "foxglove.SceneEntityDeletion")]
pub struct SceneEntityDeletion {
    /// Only entities older than this are removed.
    pub timestamp: Time,
    /// 0: the entity `id`; 1: every entity on the topic.
    #[serde(rename = "type")]
    #[schemars(range(max = 1))]
    pub deletion_type: u8,
    /// The entity, for type 0.
    pub id: String,
}

/// `foxglove.SceneUpdate`: entities to remove, then entities to add or replace.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[schemars(title = "foxglove.SceneUpdate")]
pub struct SceneUpdate {
    /// Removals, applied first.
    pub deletions: Vec<SceneEntityDeletion>,
    /// Entities to add or replace.
    pub entities: Vec<SceneEntity>,
}

/// `foxglove.Log`: one line of a log, which Foxglove's Log panel lists, filters by level and
/// seeks to. Every `msmr.Event` of a session is also written as one.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, JsonSchema)]
#[schemars(title = "foxglove.Log")]
pub struct Log<'a> {
    /// When it happened.
    pub timestamp: Time,
    /// Foxglove's level: 1 debug, 2 info, 3 warning, 4 error, 5 fatal.
    #[schemars(range(min = 0, max = 5))]
    pub level: u8,
    /// The line.
    pub message: Cow<'a, str>,
    /// Who logged it: the robot.
    pub name: Cow<'a, str>,
    /// Source file (empty: not from code).
    pub file: Cow<'a, str>,
    /// Source line (0: not from code).
    pub line: u32,
}

impl<'a> Log<'a> {
    /// The log line of `event`: e-stops and faults are errors, watchdog stops and refused
    /// input warnings, the rest information; the message is `kind: detail`.
    pub fn of_event(event: &'a crate::Event) -> Self {
        use crate::EventKind;
        let level = match event.kind {
            EventKind::Estop | EventKind::Fault => 4,
            EventKind::Watchdog | EventKind::BadInput => 3,
            _ => 2,
        };
        Self {
            timestamp: Time::from_ns(event.stamp_ns),
            level,
            message: Cow::Owned(format!("{}: {}", event.kind, event.detail)),
            name: Cow::Borrowed(event.robot.as_str()),
            file: Cow::Borrowed(""),
            line: 0,
        }
    }
}

fn schema_bytes<T: JsonSchema>() -> Vec<u8> {
    let schema = SchemaSettings::draft2020_12()
        .with(|settings| settings.inline_subschemas = true)
        .into_generator()
        .into_root_schema_for::<T>();
    // A schema is a JSON object of strings and numbers: serialising it cannot fail.
    serde_json::to_vec(&schema).unwrap_or_default()
}

/// The JSON Schema of `foxglove.FrameTransforms`, generated once.
pub fn frame_transforms_schema() -> &'static [u8] {
    static SCHEMA: OnceLock<Vec<u8>> = OnceLock::new();
    SCHEMA.get_or_init(schema_bytes::<FrameTransforms<'static>>)
}

/// The JSON Schema of `foxglove.Log`, generated once.
pub fn log_schema() -> &'static [u8] {
    static SCHEMA: OnceLock<Vec<u8>> = OnceLock::new();
    SCHEMA.get_or_init(schema_bytes::<Log<'static>>)
}

/// The JSON Schema of `foxglove.SceneUpdate`, generated once.
pub fn scene_update_schema() -> &'static [u8] {
    static SCHEMA: OnceLock<Vec<u8>> = OnceLock::new();
    SCHEMA.get_or_init(schema_bytes::<SceneUpdate>)
}

/// The nominal box a module is drawn as. A `RobotState` carries no geometry, so this is a
/// drawing size, not a measurement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModuleShape {
    /// Along the module's heading, m.
    pub length_m: f64,
    /// Across, m.
    pub width_m: f64,
    /// Above the surface, m.
    pub height_m: f64,
}

impl Default for ModuleShape {
    /// About the paper's crawler: modules 0.258 m apart, so a 0.2 m box leaves the hitch visible.
    fn default() -> Self {
        Self {
            length_m: 0.2,
            width_m: 0.16,
            height_m: 0.06,
        }
    }
}

const FRONT_BLUE: Color = Color {
    r: 0.1,
    g: 0.3,
    b: 0.9,
    a: 1.0,
};
const REAR_RED: Color = Color {
    r: 0.9,
    g: 0.15,
    b: 0.1,
    a: 1.0,
};
const MODULE_GREY: Color = Color {
    r: 0.55,
    g: 0.58,
    b: 0.62,
    a: 0.9,
};
/// Width of the drawn paths, m.
const PATH_THICKNESS_M: f64 = 0.008;

/// Turns one robot's states into Foxglove messages; keeps the frame names and the path piece
/// since the last scene update.
#[derive(Debug, Clone)]
pub struct SceneBuilder {
    robot: RobotId,
    shape: ModuleShape,
    frames: Vec<String>,
    front_path: Vec<Point3>,
    rear_path: Vec<Point3>,
    last_scene_ns: Option<u64>,
    next_piece: u64,
}

impl SceneBuilder {
    /// A builder for `robot`'s states, drawing modules as `shape`.
    pub fn new(robot: RobotId, shape: ModuleShape) -> Self {
        Self {
            robot,
            shape,
            frames: Vec::new(),
            front_path: Vec::new(),
            rear_path: Vec::new(),
            last_scene_ns: None,
            next_piece: 0,
        }
    }

    /// Frame name of module `index`: `{robot}/module_{index}`.
    pub fn module_frame(robot: &RobotId, index: usize) -> String {
        format!("{robot}/module_{index}")
    }

    fn ensure_frames(&mut self, modules: usize) {
        while self.frames.len() < modules {
            let index = self.frames.len();
            self.frames.push(Self::module_frame(&self.robot, index));
        }
    }

    /// One transform from [`WORLD_FRAME`] to each module's frame, stamped with the state's stamp.
    pub fn frame_transforms(&mut self, state: &RobotState) -> FrameTransforms<'_> {
        self.ensure_frames(state.modules.len());
        let timestamp = Time::from_ns(state.stamp_ns);
        let transforms = state
            .modules
            .iter()
            .zip(&self.frames)
            .map(|(module, frame)| FrameTransform {
                timestamp,
                parent_frame_id: Cow::Borrowed(WORLD_FRAME),
                child_frame_id: Cow::Borrowed(frame.as_str()),
                translation: Vector3 {
                    x: module.x,
                    y: module.y,
                    z: 0.0,
                },
                rotation: Quaternion::from_yaw(module.theta),
            })
            .collect();
        FrameTransforms { transforms }
    }

    /// Adds the state's front and rear module centres to the path, and returns a scene update
    /// when the first state or [`SCENE_PERIOD_NS`] of log time has passed since the last one.
    pub fn observe(&mut self, state: &RobotState, log_time_ns: u64) -> Option<SceneUpdate> {
        let (Some(front), Some(rear)) = (state.modules.first(), state.modules.last()) else {
            return None;
        };
        push_if_moved(&mut self.front_path, front.x, front.y);
        if state.modules.len() > 1 {
            push_if_moved(&mut self.rear_path, rear.x, rear.y);
        }
        let due = self
            .last_scene_ns
            .is_none_or(|last| log_time_ns.saturating_sub(last) >= SCENE_PERIOD_NS);
        if !due {
            return None;
        }
        self.last_scene_ns = Some(log_time_ns);
        Some(self.scene(state))
    }

    fn scene(&mut self, state: &RobotState) -> SceneUpdate {
        self.ensure_frames(state.modules.len());
        let timestamp = Time::from_ns(state.stamp_ns);
        let shape = self.shape;
        let mut entities: Vec<SceneEntity> = self
            .frames
            .iter()
            .take(state.modules.len())
            .map(|frame| {
                let mut entity = SceneEntity::new(timestamp, frame.clone(), frame.clone(), true);
                entity.cubes.push(CubePrimitive {
                    pose: Pose {
                        position: Vector3 {
                            z: shape.height_m / 2.0,
                            ..Vector3::default()
                        },
                        orientation: Quaternion::IDENTITY,
                    },
                    size: Vector3 {
                        x: shape.length_m,
                        y: shape.width_m,
                        z: shape.height_m,
                    },
                    color: MODULE_GREY,
                });
                entity
            })
            .collect();
        if let Some(front) = entities.first_mut() {
            front.arrows.push(ArrowPrimitive {
                pose: Pose {
                    position: Vector3 {
                        z: shape.height_m,
                        ..Vector3::default()
                    },
                    orientation: Quaternion::IDENTITY,
                },
                shaft_length: shape.length_m * 0.6,
                shaft_diameter: 0.01,
                head_length: shape.length_m * 0.2,
                head_diameter: 0.03,
                color: FRONT_BLUE,
            });
            front.texts.push(TextPrimitive {
                pose: Pose {
                    position: Vector3 {
                        z: shape.height_m * 3.0,
                        ..Vector3::default()
                    },
                    orientation: Quaternion::IDENTITY,
                },
                billboard: true,
                font_size: 14.0,
                scale_invariant: true,
                color: Color {
                    r: 1.0,
                    g: 1.0,
                    b: 1.0,
                    a: 1.0,
                },
                text: format!("{} ({})", self.robot, state.mode),
            });
        }
        if self.front_path.len() > 1 || self.rear_path.len() > 1 {
            let id = format!("{}/path_{}", self.robot, self.next_piece);
            self.next_piece += 1;
            let mut piece = SceneEntity::new(timestamp, WORLD_FRAME.to_owned(), id, false);
            for (path, color) in [
                (&mut self.front_path, FRONT_BLUE),
                (&mut self.rear_path, REAR_RED),
            ] {
                if path.len() < 2 {
                    continue;
                }
                // The next piece starts where this one ends, so the drawn path has no gaps.
                let last = path.last().copied();
                piece.lines.push(path_line(std::mem::take(path), color));
                path.extend(last);
            }
            entities.push(piece);
        }
        SceneUpdate {
            deletions: Vec::new(),
            entities,
        }
    }
}

fn push_if_moved(path: &mut Vec<Point3>, x: f64, y: f64) {
    crate::path::push_if_moved(path, Point3 { x, y, z: 0.0 }, |p| (p.x, p.y), PATH_STEP_M);
}

fn path_line(points: Vec<Point3>, color: Color) -> LinePrimitive {
    LinePrimitive {
        line_type: LineType::LineStrip,
        pose: Pose::default(),
        thickness: PATH_THICKNESS_M,
        scale_invariant: false,
        points,
        color,
        colors: Vec::new(),
        indices: Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::state::ModuleState;

    fn state(stamp_ns: u64, xs: &[(f64, f64, f64)]) -> RobotState {
        RobotState {
            robot: RobotId::new("r1").expect("id"),
            seq: 0,
            stamp_ns,
            mode: crate::Mode::Teleop,
            modules: xs
                .iter()
                .map(|&(x, y, theta)| ModuleState {
                    x,
                    y,
                    theta,
                    ..ModuleState::default()
                })
                .collect(),
            joints: Vec::new(),
            cmd: crate::CmdInForce { v: 0.0, omega: 0.0 },
            last_cmd: None,
            estop_input: false,
        }
    }

    #[test]
    fn a_time_splits_into_seconds_and_nanoseconds() {
        assert_eq!(
            Time::from_ns(1_765_700_000_123_456_789),
            Time {
                sec: 1_765_700_000,
                nsec: 123_456_789
            }
        );
    }

    #[test]
    fn a_yaw_of_a_quarter_turn_is_a_half_angle_quaternion() {
        // q = (0, 0, sin(theta/2), cos(theta/2)); theta = pi/2 gives sin = cos = 1/sqrt 2.
        let q = Quaternion::from_yaw(std::f64::consts::FRAC_PI_2);
        assert!((q.z - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-12);
        assert!((q.w - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-12);
        assert_eq!((q.x, q.y), (0.0, 0.0));
    }

    #[test]
    fn each_module_gets_a_transform_from_world() -> Result<(), serde_json::Error> {
        let mut builder =
            SceneBuilder::new(RobotId::new("r1").expect("id"), ModuleShape::default());
        let tf = builder.frame_transforms(&state(5, &[(1.0, 2.0, 0.0), (0.742, 2.0, 0.0)]));
        let json = serde_json::to_value(&tf)?;
        assert_eq!(json["transforms"][1]["parent_frame_id"], "world");
        assert_eq!(json["transforms"][1]["child_frame_id"], "r1/module_1");
        assert_eq!(json["transforms"][1]["translation"]["x"], 0.742);
        assert_eq!(
            json["transforms"][0]["timestamp"],
            serde_json::json!({"sec": 0, "nsec": 5})
        );
        assert_eq!(json["transforms"][0]["rotation"]["w"], 1.0);
        Ok(())
    }

    #[test]
    fn scenes_come_once_per_period_with_the_path_since_the_last_one() {
        let mut builder =
            SceneBuilder::new(RobotId::new("r1").expect("id"), ModuleShape::default());
        // The first state draws the modules; one point is no path yet.
        let first = builder.observe(&state(0, &[(0.0, 0.0, 0.0), (-0.258, 0.0, 0.0)]), 0);
        let first = first.expect("the first state makes a scene");
        assert_eq!(first.entities.len(), 2);
        assert!(
            first
                .entities
                .iter()
                .all(|e| e.frame_locked && e.cubes.len() == 1)
        );
        // 0.5 cm moves are below the 1 cm step: not stored. 2 cm moves are.
        for i in 1..50u64 {
            let x = i as f64 * 0.02;
            let scene = builder.observe(
                &state(i, &[(x, 0.0, 0.0), (x - 0.258, 0.0, 0.0)]),
                i * 20_000_000,
            );
            assert!(scene.is_none(), "state {i} is within the period");
        }
        let update = builder
            .observe(
                &state(50, &[(1.0, 0.0, 0.0), (0.742, 0.0, 0.0)]),
                1_000_000_000,
            )
            .expect("a period has passed");
        let piece = update.entities.last().expect("a path piece");
        assert_eq!(piece.id, "r1/path_0");
        assert_eq!(piece.frame_id, "world");
        // 0, 0.02, ..., 0.98, 1.0: 51 front points, 51 rear points.
        assert_eq!(piece.lines.len(), 2);
        assert_eq!(piece.lines[0].points.len(), 51);
        assert_eq!(piece.lines[0].color, FRONT_BLUE);
        assert_eq!(piece.lines[1].color, REAR_RED);
        // The next piece starts at the last point of this one.
        let next = builder
            .observe(
                &state(100, &[(1.5, 0.0, 0.0), (1.242, 0.0, 0.0)]),
                2_000_000_000,
            )
            .expect("another period");
        let piece = next.entities.last().expect("a path piece");
        assert_eq!(piece.id, "r1/path_1");
        assert_eq!(piece.lines[0].points[0].x, 1.0);
        assert_eq!(piece.lines[0].points.len(), 2);
    }

    #[test]
    fn schemas_carry_foxglove_names_and_inline_everything() -> Result<(), serde_json::Error> {
        let tf: serde_json::Value = serde_json::from_slice(frame_transforms_schema())?;
        assert_eq!(tf["title"], FRAME_TRANSFORMS);
        let item = &tf["properties"]["transforms"]["items"];
        assert_eq!(item["title"], "foxglove.FrameTransform");
        assert_eq!(
            item["properties"]["rotation"]["title"],
            "foxglove.Quaternion"
        );
        assert_eq!(item["properties"]["timestamp"]["title"], "time");
        let scene: serde_json::Value = serde_json::from_slice(scene_update_schema())?;
        assert_eq!(scene["title"], SCENE_UPDATE);
        let entity = &scene["properties"]["entities"]["items"]["properties"];
        for field in [
            "arrows",
            "cubes",
            "spheres",
            "cylinders",
            "lines",
            "triangles",
            "texts",
            "models",
        ] {
            assert_eq!(entity[field]["type"], "array", "{field}");
        }
        assert_eq!(
            entity["lines"]["items"]["properties"]["type"]["oneOf"][2]["const"],
            2
        );
        let text = String::from_utf8_lossy(scene_update_schema()).into_owned();
        assert!(!text.contains("$ref"), "subschemas must be inlined");
        Ok(())
    }
}
