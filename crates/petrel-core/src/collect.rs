//! Expert demonstrations (DESIGN §1 "The data"), produced the way a pilot would
//! fly them: random starts and goals in random *training* obstacle fields, an
//! expert that takes either side of each obstacle in the way (so the data is
//! multimodal), and pilot-like smooth velocity noise. Episodes are stored with
//! bincode 2 (serde) behind a header with the generator's settings and seed;
//! the joystick recorder writes the same format.
//!
//! Disjointness from the evaluation: training fields hold static spheres only
//! (every evaluation scenario but `static` has moving ones), and an episode
//! whose start and goal both fall near those of an excluded task (the
//! project's scenario files) is redrawn.

use crate::geometry::{dist, dot, norm, perpendicular};
use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::io::{Read, Write};
use std::path::Path;

/// File magic and format version of a dataset.
pub const MAGIC: &[u8; 8] = b"PETRELDS";
/// 2: the settings carry `speed_cap` (the expert's speed norm bound).
pub const FORMAT_VERSION: u32 = 2;

/// Settings of the scripted pilot, with their defaults.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CollectSettings {
    pub dim: usize,
    pub episodes: usize,
    pub dt: f64,
    pub u_max: f64,
    pub robot_radius: f64,
    pub margin: f64,
    /// Side length range of the cubic workspace (m).
    pub workspace: [f64; 2],
    /// Obstacle count and radius ranges.
    pub obstacles: [usize; 2],
    pub obstacle_radius: [f64; 2],
    /// Fraction of obstacles placed across the start-goal line.
    pub in_the_way: f64,
    /// Extra clearance the expert keeps beyond the margin (range, m).
    pub expert_clearance: [f64; 2],
    /// Cruise speed range (m/s, norm).
    pub speed: [f64; 2],
    /// The expert's speed *norm* never exceeds `speed_cap * u_max` (noise
    /// included): a model trained in the goal-aligned frame then proposes
    /// speeds within the vehicle's bound in every direction, not only along
    /// the world's axes (each axis is still clamped to `u_max`).
    pub speed_cap: f64,
    /// Ornstein-Uhlenbeck velocity noise: rate (1/s) and std (m/s).
    pub noise_rate: f64,
    pub noise_std: f64,
    pub max_steps: usize,
    /// Tasks the training distribution must avoid: (start, goal, radius).
    pub excluded: Vec<ExcludedTask>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExcludedTask {
    pub start: Vec<f64>,
    pub goal: Vec<f64>,
    pub radius: f64,
}

impl Default for CollectSettings {
    fn default() -> Self {
        CollectSettings {
            dim: 2,
            episodes: 3000,
            dt: 0.1,
            u_max: 1.0,
            robot_radius: 0.2,
            margin: 0.2,
            workspace: [8.0, 14.0],
            obstacles: [2, 9],
            obstacle_radius: [0.3, 1.1],
            in_the_way: 0.6,
            expert_clearance: [0.1, 0.45],
            speed: [0.75, 1.1],
            speed_cap: 0.95,
            noise_rate: 1.5,
            noise_std: 0.15,
            max_steps: 600,
            excluded: Vec::new(),
        }
    }
}

/// A static sphere of a training field.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sphere {
    pub center: Vec<f64>,
    pub radius: f64,
}

/// One demonstration: positions `(T+1) x dim`, controls `T x dim`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    pub goal: Vec<f64>,
    pub positions: Vec<f64>,
    pub controls: Vec<f64>,
    pub obstacles: Vec<Sphere>,
    /// Which side the expert took at each obstacle it went around (+1/-1 in 2D).
    pub sides: Vec<i8>,
}

impl Episode {
    pub fn steps(&self) -> usize {
        self.controls.len() / self.goal.len()
    }
}

/// The header of a dataset file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DatasetHeader {
    pub format_version: u32,
    /// "scripted" or "joystick".
    pub source: String,
    pub seed: u64,
    pub settings: CollectSettings,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Dataset {
    pub header: DatasetHeader,
    pub episodes: Vec<Episode>,
}

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{file}: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}: not a Petrel dataset (bad magic)")]
    BadMagic { file: String },
    #[error("{file}: dataset format {found}, this build reads {FORMAT_VERSION}")]
    Version { file: String, found: u32 },
    #[error("{file}: corrupt dataset: {message}")]
    Corrupt { file: String, message: String },
    #[error("invalid collect settings: {0}")]
    Settings(String),
}

impl Dataset {
    /// Writes `MAGIC`, the format version, then the bincode body.
    pub fn save(&self, path: &Path) -> Result<(), DatasetError> {
        let file = path.display().to_string();
        let io = |source| DatasetError::Io {
            file: file.clone(),
            source,
        };
        let body =
            bincode::serde::encode_to_vec(self, bincode::config::standard()).map_err(|e| DatasetError::Corrupt {
                file: file.clone(),
                message: e.to_string(),
            })?;
        let mut f = std::fs::File::create(path).map_err(io)?;
        f.write_all(MAGIC).map_err(io)?;
        f.write_all(&FORMAT_VERSION.to_le_bytes()).map_err(io)?;
        f.write_all(&body).map_err(io)?;
        Ok(())
    }

    pub fn load(path: &Path) -> Result<Dataset, DatasetError> {
        let file = path.display().to_string();
        let io = |source| DatasetError::Io {
            file: file.clone(),
            source,
        };
        let mut bytes = Vec::new();
        std::fs::File::open(path)
            .map_err(io)?
            .read_to_end(&mut bytes)
            .map_err(io)?;
        if bytes.len() < 12 || &bytes[..8] != MAGIC {
            return Err(DatasetError::BadMagic { file });
        }
        let version = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
        if version != FORMAT_VERSION {
            return Err(DatasetError::Version { file, found: version });
        }
        let (ds, _): (Dataset, usize) = bincode::serde::decode_from_slice(&bytes[12..], bincode::config::standard())
            .map_err(|e| DatasetError::Corrupt {
                file: file.clone(),
                message: e.to_string(),
            })?;
        Ok(ds)
    }

    /// SHA-256 of the file's bytes, for the model manifest.
    pub fn file_hash(path: &Path) -> Result<String, DatasetError> {
        use sha2::{Digest, Sha256};
        let bytes = std::fs::read(path).map_err(|source| DatasetError::Io {
            file: path.display().to_string(),
            source,
        })?;
        Ok(format!("{:x}", Sha256::digest(&bytes)))
    }
}

fn range(rng: &mut ChaCha8Rng, r: [f64; 2]) -> f64 {
    if r[1] > r[0] {
        rng.random_range(r[0]..r[1])
    } else {
        r[0]
    }
}

/// A random unit vector orthogonal to the unit vector `t` (either side in 2D,
/// any side in 3D).
fn random_side(rng: &mut ChaCha8Rng, t: &[f64]) -> (Vec<f64>, i8) {
    let sign: i8 = if rng.random_bool(0.5) { 1 } else { -1 };
    let p = perpendicular(t);
    if t.len() == 2 {
        return (p.iter().map(|x| x * sign as f64).collect(), sign);
    }
    // 3D: rotate the perpendicular about t by a random angle.
    let q = [
        t[1] * p[2] - t[2] * p[1],
        t[2] * p[0] - t[0] * p[2],
        t[0] * p[1] - t[1] * p[0],
    ];
    let th: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let v: Vec<f64> = (0..3).map(|a| th.cos() * p[a] + th.sin() * q[a]).collect();
    (v, sign)
}

/// First obstacle (by distance along the segment) that the segment a-b passes
/// within `inflate(j)` of: returns (obstacle, parameter along the segment).
fn first_hit(a: &[f64], b: &[f64], obstacles: &[Sphere], inflate: &[f64]) -> Option<(usize, f64)> {
    let d: Vec<f64> = b.iter().zip(a).map(|(x, y)| x - y).collect();
    let len2 = dot(&d, &d).max(1e-12);
    let mut best: Option<(usize, f64)> = None;
    for (j, o) in obstacles.iter().enumerate() {
        let ac: Vec<f64> = o.center.iter().zip(a).map(|(c, x)| c - x).collect();
        let s = (dot(&ac, &d) / len2).clamp(0.0, 1.0);
        let closest: Vec<f64> = a.iter().zip(&d).map(|(x, di)| x + s * di).collect();
        if dist(&closest, &o.center) < inflate[j] && best.is_none_or(|(_, bs)| s < bs) {
            best = Some((j, s));
        }
    }
    best
}

/// The expert's waypoint path around the field: for the first obstacle in the
/// way of a segment, a waypoint beside it on a randomly chosen side.
fn expert_path(
    rng: &mut ChaCha8Rng,
    start: &[f64],
    goal: &[f64],
    obstacles: &[Sphere],
    keep: &[f64],
) -> Option<(Vec<Vec<f64>>, Vec<i8>)> {
    let mut path = vec![start.to_vec(), goal.to_vec()];
    let mut sides = Vec::new();
    for _ in 0..24 {
        let mut changed = false;
        for i in 0..path.len() - 1 {
            if let Some((j, _)) = first_hit(&path[i], &path[i + 1], obstacles, keep) {
                let o = &obstacles[j];
                let d: Vec<f64> = path[i + 1].iter().zip(&path[i]).map(|(x, y)| x - y).collect();
                let t: Vec<f64> = d.iter().map(|x| x / norm(&d).max(1e-9)).collect();
                // The side the segment already passes on, if it is clearly one.
                let ac: Vec<f64> = o.center.iter().zip(&path[i]).map(|(c, x)| c - x).collect();
                let along = dot(&ac, &t);
                let off: Vec<f64> = (0..t.len()).map(|a| path[i][a] + along * t[a] - o.center[a]).collect();
                let (mut side, mut sign) = random_side(rng, &t);
                if norm(&off) > 0.6 * keep[j] {
                    // Already well to one side: keep it (a pilot would).
                    side = off.iter().map(|x| x / norm(&off)).collect();
                    sign = 0;
                }
                let w: Vec<f64> = (0..t.len()).map(|a| o.center[a] + 1.25 * keep[j] * side[a]).collect();
                if obstacles.iter().zip(keep).any(|(q, k)| dist(&w, &q.center) < *k) {
                    return None;
                }
                path.insert(i + 1, w);
                sides.push(sign);
                changed = true;
                break;
            }
        }
        if !changed {
            return Some((path, sides));
        }
    }
    None
}

/// Generates one episode, or `None` when the draw is rejected.
fn episode(rng: &mut ChaCha8Rng, s: &CollectSettings) -> Option<Episode> {
    let dim = s.dim;
    let side = range(rng, s.workspace);
    let lo = 0.5 + s.robot_radius;
    let hi = side - lo;
    let start: Vec<f64> = (0..dim).map(|_| rng.random_range(lo..hi)).collect();
    let goal: Vec<f64> = (0..dim).map(|_| rng.random_range(lo..hi)).collect();
    if dist(&start, &goal) < 3.0 {
        return None;
    }
    let near = |a: &[f64], b: &[f64], r: f64| a.len() == b.len() && dist(a, b) < r;
    if s.excluded
        .iter()
        .any(|e| near(&start, &e.start, e.radius) && near(&goal, &e.goal, e.radius))
    {
        return None;
    }
    let n = rng.random_range(s.obstacles[0]..=s.obstacles[1]);
    let mut obstacles: Vec<Sphere> = Vec::new();
    let mut tries = 0;
    while obstacles.len() < n && tries < 200 {
        tries += 1;
        let radius = range(rng, s.obstacle_radius);
        let center: Vec<f64> = if rng.random_bool(s.in_the_way) {
            let f: f64 = rng.random_range(0.2..0.8);
            let base: Vec<f64> = start.iter().zip(&goal).map(|(a, b)| a + f * (b - a)).collect();
            base.iter().map(|x| x + rng.random_range(-1.0..1.0) * radius).collect()
        } else {
            (0..dim).map(|_| rng.random_range(0.0..side)).collect()
        };
        let room = radius + s.robot_radius + s.margin + 0.3;
        if dist(&center, &start) < room || dist(&center, &goal) < room {
            continue;
        }
        obstacles.push(Sphere { center, radius });
    }
    let extra = range(rng, s.expert_clearance);
    let keep: Vec<f64> = obstacles
        .iter()
        .map(|o| o.radius + s.robot_radius + s.margin + extra)
        .collect();
    let (path, sides) = expert_path(rng, &start, &goal, &obstacles, &keep)?;
    if path.iter().any(|w| w.iter().any(|x| *x < lo - 0.3 || *x > hi + 0.3)) {
        return None;
    }
    // Fly it: pursuit of a look-ahead point with OU velocity noise.
    let speed = range(rng, s.speed);
    let mut p = start.clone();
    let mut positions = p.clone();
    let mut controls = Vec::new();
    let mut noise = vec![0.0; dim];
    let mut seg = 0usize;
    let decay = (-s.noise_rate * s.dt).exp();
    let kick = s.noise_std * (1.0 - decay * decay).sqrt();
    for _ in 0..s.max_steps {
        // Advance along the path once the next waypoint is close.
        while seg + 1 < path.len() - 1 && dist(&p, &path[seg + 1]) < 0.45 {
            seg += 1;
        }
        let target = &path[seg + 1];
        let to: Vec<f64> = target.iter().zip(&p).map(|(t, x)| t - x).collect();
        let dg = dist(&p, &goal);
        let v_des = speed.min(1.2 * dg);
        let dir = norm(&to).max(1e-9);
        for a in 0..dim {
            let z: f64 = StandardNormal.sample(rng);
            noise[a] = decay * noise[a] + kick * z;
        }
        let fade = (dg / 1.0).min(1.0);
        let mut u: Vec<f64> = (0..dim)
            .map(|a| (v_des * to[a] / dir + fade * noise[a]).clamp(-s.u_max, s.u_max))
            .collect();
        let (speed_now, cap) = (norm(&u), s.speed_cap * s.u_max);
        if speed_now > cap {
            u.iter_mut().for_each(|x| *x *= cap / speed_now);
        }
        for a in 0..dim {
            p[a] += s.dt * u[a];
        }
        controls.extend_from_slice(&u);
        positions.extend_from_slice(&p);
        // The expert never breaks the margin nor leaves the box.
        if obstacles
            .iter()
            .any(|o| dist(&p, &o.center) - o.radius - s.robot_radius < s.margin)
            || p.iter().any(|x| *x < 0.0 || *x > side)
        {
            return None;
        }
        if dg < 0.1 {
            return Some(Episode {
                goal,
                positions,
                controls,
                obstacles,
                sides,
            });
        }
    }
    None
}

/// Collects `settings.episodes` accepted episodes from `seed`; `progress` is
/// called with the count so far.
pub fn collect(
    settings: &CollectSettings,
    seed: u64,
    mut progress: impl FnMut(usize),
) -> Result<Dataset, DatasetError> {
    if settings.dim != 2 && settings.dim != 3 {
        return Err(DatasetError::Settings(format!(
            "dim must be 2 or 3, got {}",
            settings.dim
        )));
    }
    if settings.episodes == 0 || settings.dt <= 0.0 || settings.u_max <= 0.0 {
        return Err(DatasetError::Settings("episodes, dt and u_max must be positive".into()));
    }
    if !(settings.speed_cap > 0.0 && settings.speed_cap <= 1.0) {
        return Err(DatasetError::Settings(format!(
            "speed_cap must be in (0, 1] (a fraction of u_max), got {}",
            settings.speed_cap
        )));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut episodes = Vec::with_capacity(settings.episodes);
    let mut draws = 0usize;
    while episodes.len() < settings.episodes {
        draws += 1;
        if draws > 200 * settings.episodes {
            return Err(DatasetError::Settings(
                "almost every draw was rejected: the settings leave no room".into(),
            ));
        }
        if let Some(e) = episode(&mut rng, settings) {
            episodes.push(e);
            progress(episodes.len());
        }
    }
    Ok(Dataset {
        header: DatasetHeader {
            format_version: FORMAT_VERSION,
            source: "scripted".into(),
            seed,
            settings: settings.clone(),
        },
        episodes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn experts_keep_the_margin_and_reach_the_goal_in_2d_and_3d() {
        for dim in [2, 3] {
            let mut top: f64 = 0.0;
            let s = CollectSettings {
                dim,
                episodes: 40,
                ..CollectSettings::default()
            };
            let ds = collect(&s, 5, |_| {}).unwrap();
            for e in &ds.episodes {
                let t = e.steps();
                assert_eq!(e.positions.len(), (t + 1) * dim);
                let last = &e.positions[t * dim..];
                assert!(dist(last, &e.goal) < 0.1 + 1e-9);
                assert!(e.controls.iter().all(|u| u.abs() <= s.u_max + 1e-12));
                // The speed norm stays within the cap, and the expert does fly at it.
                let speeds: Vec<f64> = e.controls.chunks(dim).map(norm).collect();
                assert!(speeds.iter().all(|v| *v <= s.speed_cap * s.u_max + 1e-12));
                top = speeds.iter().copied().fold(top, f64::max);
                for k in 0..=t {
                    let p = &e.positions[k * dim..(k + 1) * dim];
                    for o in &e.obstacles {
                        assert!(dist(p, &o.center) - o.radius - s.robot_radius >= s.margin);
                    }
                }
            }
            assert!(top > 0.9 * s.speed_cap * s.u_max, "the fastest command was {top}");
        }
    }

    #[test]
    fn a_speed_cap_outside_its_range_is_refused() {
        for cap in [0.0, -0.5, 1.2, f64::NAN] {
            let s = CollectSettings {
                episodes: 1,
                speed_cap: cap,
                ..CollectSettings::default()
            };
            assert!(matches!(collect(&s, 0, |_| {}), Err(DatasetError::Settings(m)) if m.contains("speed_cap")));
        }
    }

    #[test]
    fn the_data_is_multimodal() {
        // Across episodes the expert goes round obstacles on both sides.
        let ds = collect(
            &CollectSettings {
                episodes: 200,
                ..CollectSettings::default()
            },
            1,
            |_| {},
        )
        .unwrap();
        let sides: Vec<i8> = ds.episodes.iter().flat_map(|e| e.sides.iter().copied()).collect();
        let left = sides.iter().filter(|s| **s == 1).count();
        let right = sides.iter().filter(|s| **s == -1).count();
        assert!(left > 30 && right > 30, "left {left} right {right}");
    }

    #[test]
    fn datasets_round_trip_and_reject_other_files() {
        let ds = collect(
            &CollectSettings {
                episodes: 5,
                ..CollectSettings::default()
            },
            2,
            |_| {},
        )
        .unwrap();
        let dir = std::env::temp_dir().join(format!("petrel-ds-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("d.bin");
        ds.save(&f).unwrap();
        assert_eq!(Dataset::load(&f).unwrap(), ds);
        std::fs::write(dir.join("bad.bin"), b"not a dataset at all").unwrap();
        assert!(matches!(
            Dataset::load(&dir.join("bad.bin")),
            Err(DatasetError::BadMagic { .. })
        ));
        // Same seed, same data.
        let again = collect(
            &CollectSettings {
                episodes: 5,
                ..CollectSettings::default()
            },
            2,
            |_| {},
        )
        .unwrap();
        assert_eq!(again, ds);
    }
}
