//! Foxglove messages made from the SLAM's state and the plain records: transforms, poses, the experience map and the
//! trajectories as scene entities, the pose-cell image. Only the SDK's typed schemas (`foxglove::messages`).

use foxglove::bytes::Bytes;
use foxglove::messages::{
    line_primitive, scene_entity_deletion, Color, FrameTransform, FrameTransforms, LinePrimitive, Point3, Pose,
    PoseInFrame, Quaternion, RawImage, SceneEntity, SceneEntityDeletion, SceneUpdate, SpherePrimitive, Timestamp,
    Vector3,
};
use nalgebra::{Isometry3, UnitQuaternion};

use crate::core::experience_map::ExperienceMap;
use crate::core::Hippo3d;

/// The map frame (NED, origin at the first experience).
pub const MAP_FRAME: &str = "ned";
/// The vehicle's body frame (FRD).
pub const BODY_FRAME: &str = "base_link";
/// The frame Foxglove draws in (ENU), the root of `/tf`.
pub const WORLD_FRAME: &str = "world";

/// A Foxglove time from µs.
pub fn stamp(t_us: u64) -> Timestamp {
    let sec = u32::try_from(t_us / 1_000_000).unwrap_or(u32::MAX);
    Timestamp::new(sec, (t_us % 1_000_000) as u32 * 1000)
}

/// A logged coordinate, at the precision the autopilot is sent (f32: 0.1 mm at 1 km, 1e-7 of a unit quaternion).
/// The schemas carry doubles; the bits below an f32's are zero, so the log compresses them away.
fn f(x: f64) -> f64 {
    x as f32 as f64
}

fn vector(v: &nalgebra::Vector3<f64>) -> Vector3 {
    Vector3 { x: f(v.x), y: f(v.y), z: f(v.z) }
}

fn point(v: &nalgebra::Vector3<f64>) -> Point3 {
    Point3 { x: f(v.x), y: f(v.y), z: f(v.z) }
}

fn quaternion(q: &UnitQuaternion<f64>) -> Quaternion {
    Quaternion { x: f(q.i), y: f(q.j), z: f(q.k), w: f(q.w) }
}

/// A Foxglove pose from an isometry.
pub fn pose(p: &Isometry3<f64>) -> Pose {
    Pose { position: Some(vector(&p.translation.vector)), orientation: Some(quaternion(&p.rotation)) }
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Option<Color> {
    Some(Color { r, g, b, a })
}

/// `parent` → `child` at `t_us`.
pub fn transform(t_us: u64, parent: &str, child: &str, parent_from_child: &Isometry3<f64>) -> FrameTransforms {
    FrameTransforms {
        transforms: vec![FrameTransform {
            timestamp: Some(stamp(t_us)),
            parent_frame_id: parent.to_string(),
            child_frame_id: child.to_string(),
            translation: Some(vector(&parent_from_child.translation.vector)),
            rotation: Some(quaternion(&parent_from_child.rotation)),
        }],
    }
}

/// `world` (ENU, as Foxglove draws) → `ned`: x_enu = y_ned, y_enu = x_ned, z_enu = −z_ned.
pub fn world_from_ned(t_us: u64) -> FrameTransforms {
    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(0.0, 0.5f64.sqrt(), 0.5f64.sqrt(), 0.0));
    transform(t_us, WORLD_FRAME, MAP_FRAME, &Isometry3::from_parts(nalgebra::Translation3::identity(), q))
}

/// A pose in the map frame.
pub fn pose_in_map(t_us: u64, map_from_body: &Isometry3<f64>) -> PoseInFrame {
    PoseInFrame { timestamp: Some(stamp(t_us)), frame_id: MAP_FRAME.to_string(), pose: Some(pose(map_from_body)) }
}

fn entity(t_us: u64, id: String) -> SceneEntity {
    SceneEntity {
        timestamp: Some(stamp(t_us)),
        frame_id: MAP_FRAME.to_string(),
        id,
        // No lifetime: an entity stays until it is replaced or deleted.
        lifetime: None,
        frame_locked: false,
        ..Default::default()
    }
}

fn line(kind: line_primitive::Type, thickness: f64, points: Vec<Point3>, rgba: [f64; 4]) -> LinePrimitive {
    LinePrimitive {
        r#type: kind as i32,
        pose: Some(pose(&Isometry3::identity())),
        thickness,
        scale_invariant: false,
        points,
        color: color(rgba[0], rgba[1], rgba[2], rgba[3]),
        colors: Vec::new(),
        indices: Vec::new(),
    }
}

/// Deletes every entity of the topic published up to `t_us` (a full snapshot follows in the same update).
fn delete_all(t_us: u64) -> SceneEntityDeletion {
    SceneEntityDeletion {
        timestamp: Some(stamp(t_us)),
        r#type: scene_entity_deletion::Type::All as i32,
        id: String::new(),
    }
}

/// Entity ids of the experience map: a snapshot holds `experiences`, `odometry_links` and `loop_closures`; an
/// increment holds the same three with `/<n>` appended, `n` counting increments.
pub const EXPERIENCES: &str = "experiences";
/// See [`EXPERIENCES`].
pub const ODOMETRY_LINKS: &str = "odometry_links";
/// See [`EXPERIENCES`].
pub const LOOP_CLOSURES: &str = "loop_closures";
/// The trajectory's entity: the whole line in a snapshot, `segment/<n>` in an increment.
pub const TRAJECTORY: &str = "trajectory";

const EXPERIENCE_RGBA: [f64; 4] = [0.1, 0.65, 0.35, 0.9];
const ODOMETRY_RGBA: [f64; 4] = [0.2, 0.4, 0.9, 0.8];
const CLOSURE_RGBA: [f64; 4] = [0.95, 0.3, 0.1, 0.9];

/// The experiences from `first_experience` on and the links from `first_link` on, as scene entities: a sphere per
/// experience, and the odometry and loop-closure links as two line lists (a snapshot's odometry links index into
/// the experiences' positions rather than repeating them). With both at 0 it is the whole map, sent
/// as a snapshot (deleting what the topic showed); otherwise it is an increment numbered `n`.
pub fn experience_map(
    t_us: u64,
    map: &ExperienceMap,
    first_experience: usize,
    first_link: usize,
    n: u64,
) -> SceneUpdate {
    let snapshot = first_experience == 0 && first_link == 0;
    let id = |base: &str| if snapshot { base.to_string() } else { format!("{base}/{n}") };
    let mut entities = Vec::new();
    let spheres: Vec<SpherePrimitive> = map
        .experiences()
        .iter()
        .skip(first_experience)
        .map(|e| SpherePrimitive {
            // Experiences are drawn as spheres at their positions; their yaw is in the map's links.
            pose: Some(pose(&Isometry3::from_parts(e.map_from_experience.translation, UnitQuaternion::identity()))),
            size: Some(Vector3 { x: 0.3, y: 0.3, z: 0.3 }),
            color: color(EXPERIENCE_RGBA[0], EXPERIENCE_RGBA[1], EXPERIENCE_RGBA[2], EXPERIENCE_RGBA[3]),
        })
        .collect();
    if !spheres.is_empty() {
        entities.push(SceneEntity { spheres, ..entity(t_us, id(EXPERIENCES)) });
    }
    let position = |i: usize| map.experiences().get(i).map(|e| point(&e.map_from_experience.translation.vector));
    for (closure, base, thickness, rgba) in
        [(false, ODOMETRY_LINKS, 0.04, ODOMETRY_RGBA), (true, LOOP_CLOSURES, 0.08, CLOSURE_RGBA)]
    {
        let links: Vec<[usize; 2]> = map
            .links()
            .iter()
            .skip(first_link)
            .filter(|l| l.loop_closure == closure && l.from.max(l.to) < map.experiences().len())
            .map(|l| [l.from, l.to])
            .collect();
        // A snapshot always has both line entities, so that a reader finds them even when empty.
        if !snapshot && links.is_empty() {
            continue;
        }
        let mut primitive = line(line_primitive::Type::LineList, thickness, Vec::new(), rgba);
        if snapshot && !closure {
            // Every experience once, the links as pairs of indices into them (an experience has one or two).
            primitive.points = (0..map.experiences().len()).filter_map(position).collect();
            primitive.indices = links.iter().flatten().map(|&i| i as u32).collect();
        } else {
            primitive.points = links.iter().flatten().filter_map(|&i| position(i)).collect();
        }
        entities.push(SceneEntity { lines: vec![primitive], ..entity(t_us, id(base)) });
    }
    SceneUpdate { deletions: if snapshot { vec![delete_all(t_us)] } else { Vec::new() }, entities }
}

/// A trajectory's positions as a line strip: the whole line as a snapshot (`n` = None), or the segment numbered
/// `n` as an increment.
pub fn trajectory(t_us: u64, positions: &[nalgebra::Vector3<f64>], n: Option<u64>, rgba: [f64; 4]) -> SceneUpdate {
    let id = match n {
        None => TRAJECTORY.to_string(),
        Some(n) => format!("{TRAJECTORY}/segment/{n}"),
    };
    let points = positions.iter().map(point).collect();
    let lines = vec![line(line_primitive::Type::LineStrip, 0.05, points, rgba)];
    SceneUpdate {
        deletions: if n.is_none() { vec![delete_all(t_us)] } else { Vec::new() },
        entities: vec![SceneEntity { lines, ..entity(t_us, id) }],
    }
}

/// The pose cells' x–y activity at the decoded z and yaw layer, as an 8-bit image (x down the rows).
pub fn pose_cell_image(t_us: u64, slam: &Hippo3d) -> RawImage {
    let cells = slam.pose_cells();
    let [nx, ny, nz, nyaw] = cells.dims();
    let c = cells.decode();
    let z = (c.z.round().max(0.0) as usize).min(nz.saturating_sub(1));
    let yaw = (c.yaw.round().max(0.0) as usize) % nyaw.max(1);
    let activity = cells.activity();
    let layer: Vec<f32> = (0..nx)
        .flat_map(|x| (0..ny).map(move |y| (x, y)))
        .map(|(x, y)| activity.get(cells.index(x, y, z, yaw)).copied().unwrap_or(0.0))
        .collect();
    let max = layer.iter().copied().fold(0.0f32, f32::max).max(1e-12);
    let data: Vec<u8> = layer.iter().map(|a| (a / max * 255.0).round().clamp(0.0, 255.0) as u8).collect();
    RawImage {
        timestamp: Some(stamp(t_us)),
        frame_id: "pose_cells".to_string(),
        width: ny as u32,
        height: nx as u32,
        encoding: "mono8".to_string(),
        step: ny as u32,
        data: Bytes::from(data),
    }
}
