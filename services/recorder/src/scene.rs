//! What Foxglove draws of a mission with no setup: `foxglove.SceneUpdate`
//! and `foxglove.PosesInFrame` messages made from the bus's messages, in the
//! frame `world` (Petrel's world frame: right-handed, z up; 2D missions at
//! z = 0).
//!
//! Per drone `<d>`:
//! - `/foxglove/<d>/obstacles` (SceneUpdate, from `petrel/<d>/obstacles`):
//!   each tracked obstacle as a solid sphere of its radius, a translucent
//!   sphere of its keep-out (radius + robot radius + safety margin: the
//!   drone's centre must stay out of it) and its forecast track as a line;
//!   obstacles the tracker dropped are deleted;
//! - `/foxglove/<d>/plan` (SceneUpdate, from `petrel/<d>/plan` and
//!   `petrel/<d>/goal`, or the goal the sampler took,
//!   `petrel/<d>/goal/active`): the chosen trajectory as a thick line
//!   (green when the plan is safe, red when not), the candidates it was
//!   chosen from as thin grey lines, the goal as a green sphere;
//! - `/foxglove/<d>/drone` (SceneUpdate, from `petrel/<d>/state/raw`): the
//!   drone as a blue sphere of its radius;
//! - `/foxglove/<d>/path` (PosesInFrame, from `petrel/<d>/state/raw`): the
//!   path flown so far, at most `path_hz` times a second.

use foxglove::messages as fx;
use foxglove::Encode;
use petrel_msgs::pb;
use std::collections::{BTreeMap, BTreeSet};

/// The frame every derived message is in.
pub const FRAME: &str = "world";

/// What the scene needs to know of the mission.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneConfig {
    /// The drone's radius (m): the drone's sphere, and part of the keep-out.
    pub robot_radius: f64,
    /// The required clearance (m) between the drone's and an obstacle's surfaces.
    pub safety_margin: f64,
    /// The path channel's rate (its messages hold the whole path so far).
    pub path_hz: f64,
}

impl Default for SceneConfig {
    /// The public scenarios' drone and margin (0.2 m each).
    fn default() -> Self {
        SceneConfig {
            robot_radius: 0.2,
            safety_margin: 0.2,
            path_hz: 5.0,
        }
    }
}

/// The two foxglove schemas the scene writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Kind {
    SceneUpdate,
    PosesInFrame,
}

impl Kind {
    pub fn schema(self) -> foxglove::Schema {
        match self {
            Kind::SceneUpdate => fx::SceneUpdate::get_schema(),
            Kind::PosesInFrame => fx::PosesInFrame::get_schema(),
        }
        .expect("foxglove's well-known messages have schemas")
    }
}

/// One derived message.
#[derive(Clone, Debug)]
pub struct Derived {
    pub topic: String,
    pub kind: Kind,
    pub data: Vec<u8>,
}

#[derive(Default)]
struct DroneScene {
    path: Vec<fx::Pose>,
    last_path_ns: Option<u64>,
    obstacles: BTreeSet<String>,
}

/// The scene of every drone seen so far.
pub struct Scene {
    config: SceneConfig,
    drones: BTreeMap<String, DroneScene>,
}

fn point(v: &[f64]) -> fx::Point3 {
    fx::Point3 {
        x: v.first().copied().unwrap_or(0.0),
        y: v.get(1).copied().unwrap_or(0.0),
        z: v.get(2).copied().unwrap_or(0.0),
    }
}

fn pose(v: &[f64]) -> fx::Pose {
    let p = point(v);
    fx::Pose {
        position: Some(fx::Vector3 { x: p.x, y: p.y, z: p.z }),
        orientation: Some(fx::Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }),
    }
}

fn color(r: f64, g: f64, b: f64, a: f64) -> fx::Color {
    fx::Color { r, g, b, a }
}

fn sphere(center: &[f64], radius: f64, c: fx::Color) -> fx::SpherePrimitive {
    let d = 2.0 * radius;
    fx::SpherePrimitive {
        pose: Some(pose(center)),
        size: Some(fx::Vector3 { x: d, y: d, z: d }),
        color: Some(c),
    }
}

/// A line strip through `points` (flat, `dim` numbers per point).
fn line(points: &[f64], dim: usize, thickness: f64, c: fx::Color) -> fx::LinePrimitive {
    fx::LinePrimitive {
        r#type: fx::line_primitive::Type::LineStrip as i32,
        pose: Some(pose(&[])),
        thickness,
        scale_invariant: false,
        points: points.chunks_exact(dim.max(1)).map(point).collect(),
        color: Some(c),
        colors: Vec::new(),
        indices: Vec::new(),
    }
}

fn timestamp(ns: u64) -> fx::Timestamp {
    fx::Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

fn entity(id: String, ns: u64) -> fx::SceneEntity {
    fx::SceneEntity {
        timestamp: Some(timestamp(ns)),
        frame_id: FRAME.to_string(),
        id,
        ..Default::default()
    }
}

fn encoded(topic: String, kind: Kind, m: &impl prost::Message) -> Derived {
    Derived {
        topic,
        kind,
        data: m.encode_to_vec(),
    }
}

impl Scene {
    pub fn new(config: SceneConfig) -> Scene {
        Scene {
            config,
            drones: BTreeMap::new(),
        }
    }

    fn drone(&mut self, d: &str) -> &mut DroneScene {
        self.drones.entry(d.to_string()).or_default()
    }

    /// A raw state: the drone's sphere, and the path when it is due.
    pub fn state(&mut self, d: &str, m: &pb::DroneState, ns: u64) -> Vec<Derived> {
        if m.position.is_empty() {
            return Vec::new();
        }
        let radius = self.config.robot_radius;
        let period_ns = (1e9 / self.config.path_hz.max(1e-3)) as u64;
        let s = self.drone(d);
        s.path.push(pose(&m.position));
        let mut drone = entity("drone".into(), ns);
        drone
            .spheres
            .push(sphere(&m.position, radius, color(0.15, 0.45, 1.0, 0.9)));
        let mut out = vec![encoded(
            format!("/foxglove/{d}/drone"),
            Kind::SceneUpdate,
            &fx::SceneUpdate {
                deletions: Vec::new(),
                entities: vec![drone],
            },
        )];
        if s.last_path_ns.is_none_or(|t| ns.saturating_sub(t) >= period_ns) {
            s.last_path_ns = Some(ns);
            out.push(encoded(
                format!("/foxglove/{d}/path"),
                Kind::PosesInFrame,
                &fx::PosesInFrame {
                    timestamp: Some(timestamp(ns)),
                    frame_id: FRAME.to_string(),
                    poses: s.path.clone(),
                },
            ));
        }
        out
    }

    /// A forecast: every obstacle's body, keep-out and track; the dropped ones deleted.
    pub fn obstacles(&mut self, d: &str, m: &pb::ObstacleForecast, ns: u64) -> Vec<Derived> {
        let dim = m.dim as usize;
        if dim == 0 {
            return Vec::new();
        }
        let keepout = self.config.robot_radius + self.config.safety_margin;
        let mut entities = Vec::new();
        let mut ids = BTreeSet::new();
        for o in &m.obstacles {
            let Some(now) = o.centers.get(..dim) else { continue };
            let id = format!("obstacle/{}", o.id);
            let mut e = entity(id.clone(), ns);
            e.spheres.push(sphere(now, o.radius, color(1.0, 0.55, 0.1, 0.9)));
            e.spheres
                .push(sphere(now, o.radius + keepout, color(1.0, 0.1, 0.1, 0.2)));
            if o.centers.len() > dim {
                e.lines.push(line(&o.centers, dim, 0.02, color(1.0, 0.55, 0.1, 0.6)));
            }
            e.metadata.push(fx::KeyValuePair {
                key: "radius".into(),
                value: format!("{:.3}", o.radius),
            });
            entities.push(e);
            ids.insert(id);
        }
        let s = self.drone(d);
        let deletions = s
            .obstacles
            .difference(&ids)
            .map(|id| fx::SceneEntityDeletion {
                timestamp: Some(timestamp(ns)),
                r#type: fx::scene_entity_deletion::Type::MatchingId as i32,
                id: id.clone(),
            })
            .collect();
        s.obstacles = ids;
        vec![encoded(
            format!("/foxglove/{d}/obstacles"),
            Kind::SceneUpdate,
            &fx::SceneUpdate { deletions, entities },
        )]
    }

    /// A plan: the chosen trajectory and the candidates.
    pub fn plan(&mut self, d: &str, m: &pb::Plan, ns: u64) -> Vec<Derived> {
        let Some(t) = &m.trajectory else { return Vec::new() };
        let mut chosen = entity("plan".into(), ns);
        let c = if m.safe {
            color(0.1, 0.85, 0.25, 1.0)
        } else {
            color(1.0, 0.1, 0.1, 1.0)
        };
        chosen.lines.push(line(&t.positions, t.dim as usize, 0.04, c));
        let mut candidates = entity("candidates".into(), ns);
        for k in &m.candidates {
            candidates
                .lines
                .push(line(&k.positions, k.dim as usize, 0.012, color(0.6, 0.6, 0.6, 0.6)));
        }
        vec![encoded(
            format!("/foxglove/{d}/plan"),
            Kind::SceneUpdate,
            &fx::SceneUpdate {
                deletions: Vec::new(),
                entities: vec![chosen, candidates],
            },
        )]
    }

    /// A goal: a green sphere.
    pub fn goal(&mut self, d: &str, m: &pb::Goal, ns: u64) -> Vec<Derived> {
        if m.position.is_empty() {
            return Vec::new();
        }
        let mut e = entity("goal".into(), ns);
        e.spheres.push(sphere(&m.position, 0.15, color(0.1, 0.85, 0.25, 0.8)));
        vec![encoded(
            format!("/foxglove/{d}/plan"),
            Kind::SceneUpdate,
            &fx::SceneUpdate {
                deletions: Vec::new(),
                entities: vec![e],
            },
        )]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message;

    fn forecast(ids: &[u32]) -> pb::ObstacleForecast {
        pb::ObstacleForecast {
            header: None,
            dim: 2,
            horizon: 1,
            dt: 0.1,
            obstacles: ids
                .iter()
                .map(|&id| pb::PredictedObstacle {
                    id,
                    radius: 0.5,
                    centers: vec![1.0, 2.0, 1.1, 2.0],
                    sigma: vec![0.0, 0.0],
                })
                .collect(),
        }
    }

    #[test]
    fn obstacles_carry_body_and_keepout_and_dropped_ones_are_deleted() {
        let mut s = Scene::new(SceneConfig::default());
        let first = s.obstacles("d", &forecast(&[1, 2]), 1);
        let u = fx::SceneUpdate::decode(first[0].data.as_slice()).unwrap();
        assert_eq!(first[0].topic, "/foxglove/d/obstacles");
        assert_eq!(u.entities.len(), 2);
        let sizes: Vec<f64> = u.entities[0].spheres.iter().map(|s| s.size.unwrap().x).collect();
        // Body 2 x 0.5; keep-out 2 x (0.5 + 0.2 + 0.2).
        assert_eq!(sizes, vec![1.0, 1.8]);
        assert_eq!(u.entities[0].lines[0].points.len(), 2);
        assert!(u.deletions.is_empty());
        let second = s.obstacles("d", &forecast(&[2]), 2);
        let u = fx::SceneUpdate::decode(second[0].data.as_slice()).unwrap();
        assert_eq!(u.deletions.len(), 1);
        assert_eq!(u.deletions[0].id, "obstacle/1");
    }

    #[test]
    fn the_path_grows_and_is_sent_at_its_rate() {
        let mut s = Scene::new(SceneConfig::default());
        let state = |x: f64| pb::DroneState {
            header: None,
            position: vec![x, 0.0],
            velocity: vec![0.0, 0.0],
        };
        let a = s.state("d", &state(0.0), 0);
        let b = s.state("d", &state(0.1), 100_000_000);
        let c = s.state("d", &state(0.2), 200_000_000);
        assert_eq!((a.len(), b.len(), c.len()), (2, 1, 2), "5 Hz: the path at 0 and 0.2 s");
        let p = fx::PosesInFrame::decode(c[1].data.as_slice()).unwrap();
        assert_eq!(p.poses.len(), 3);
        assert_eq!(p.poses[2].position.unwrap().x, 0.2);
        assert_eq!(p.poses[2].position.unwrap().z, 0.0, "2D at z = 0");
        assert_eq!(p.frame_id, FRAME);
    }

    #[test]
    fn an_unsafe_plan_is_red_and_candidates_are_drawn() {
        let mut s = Scene::new(SceneConfig::default());
        let t = pb::Trajectory {
            dim: 2,
            horizon: 1,
            dt: 0.1,
            positions: vec![0.0, 0.0, 0.1, 0.0],
            controls: vec![1.0, 0.0],
        };
        let m = pb::Plan {
            trajectory: Some(t.clone()),
            safe: false,
            candidates: vec![t.clone(), t],
            ..Default::default()
        };
        let out = s.plan("d", &m, 0);
        let u = fx::SceneUpdate::decode(out[0].data.as_slice()).unwrap();
        assert_eq!(u.entities[0].lines[0].color.unwrap().r, 1.0);
        assert_eq!(u.entities[1].lines.len(), 2);
        assert_eq!(Kind::SceneUpdate.schema().name, "foxglove.SceneUpdate");
        assert_eq!(Kind::PosesInFrame.schema().encoding, "protobuf");
    }
}
