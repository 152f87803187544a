//! The joystick recorder: a pilot flies the simulated point mass with a
//! stick (velocity command = `u_max` times the deflection, with a dead zone)
//! and every flight is written as an [`Episode`] in the dataset format of
//! `petrel collect`, so that real demonstrations can replace the scripted
//! ones. The stick is any [`InputSource`]: gilrs behind the `joystick`
//! feature, or a scripted source (tests).

use crate::collect::{CollectSettings, Dataset, DatasetHeader, Episode, FORMAT_VERSION};
use crate::geometry::dist;

/// One reading of the stick per control period.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StickSample {
    /// Deflections in [-1, 1]: x, y and (3D) z.
    pub axes: [f64; 3],
    /// The pilot ends the flight.
    pub stop: bool,
}

/// A source of stick readings, one per control period; `None` when it ends.
pub trait InputSource {
    fn next_sample(&mut self) -> Option<StickSample>;
}

/// A fixed script of readings.
pub struct ScriptedInput {
    samples: Vec<StickSample>,
    next: usize,
}

impl ScriptedInput {
    pub fn new(samples: Vec<StickSample>) -> Self {
        ScriptedInput { samples, next: 0 }
    }
}

impl InputSource for ScriptedInput {
    fn next_sample(&mut self) -> Option<StickSample> {
        let s = self.samples.get(self.next).copied();
        self.next += 1;
        s
    }
}

/// Records flights from an input source.
pub struct JoystickRecorder {
    pub settings: CollectSettings,
    /// Deflections below this are zero.
    pub deadzone: f64,
    /// The flight ends on the goal within this distance.
    pub goal_tolerance: f64,
}

impl JoystickRecorder {
    pub fn new(settings: CollectSettings) -> Self {
        JoystickRecorder {
            settings,
            deadzone: 0.08,
            goal_tolerance: 0.1,
        }
    }

    /// Flies one episode from `start` toward `goal` until the pilot stops,
    /// the goal is reached, the source ends or `max_steps` pass.
    pub fn record(&self, source: &mut dyn InputSource, start: &[f64], goal: &[f64]) -> Episode {
        let dim = self.settings.dim;
        let mut p = start.to_vec();
        let mut positions = p.clone();
        let mut controls = Vec::new();
        for _ in 0..self.settings.max_steps {
            let Some(s) = source.next_sample() else { break };
            if s.stop {
                break;
            }
            let mut u: Vec<f64> = (0..dim)
                .map(|a| {
                    let raw = if s.axes[a].is_finite() {
                        s.axes[a].clamp(-1.0, 1.0)
                    } else {
                        0.0
                    };
                    self.settings.u_max * if raw.abs() < self.deadzone { 0.0 } else { raw }
                })
                .collect();
            // A diagonal deflection flies at the expert's speed cap, as `petrel collect` does.
            let (speed, cap) = (crate::geometry::norm(&u), self.settings.speed_cap * self.settings.u_max);
            if speed > cap {
                u.iter_mut().for_each(|x| *x *= cap / speed);
            }
            for a in 0..dim {
                p[a] += self.settings.dt * u[a];
            }
            controls.extend_from_slice(&u);
            positions.extend_from_slice(&p);
            if dist(&p, goal) <= self.goal_tolerance {
                break;
            }
        }
        Episode {
            goal: goal.to_vec(),
            positions,
            controls,
            obstacles: Vec::new(),
            sides: Vec::new(),
        }
    }

    /// A dataset of recorded episodes, in the format of `petrel collect`.
    pub fn dataset(&self, episodes: Vec<Episode>) -> Dataset {
        let settings = CollectSettings {
            episodes: episodes.len(),
            ..self.settings.clone()
        };
        Dataset {
            header: DatasetHeader {
                format_version: FORMAT_VERSION,
                source: "joystick".into(),
                seed: 0,
                settings,
            },
            episodes,
        }
    }
}

/// The gilrs stick: left stick x/y, right stick y for z, South (A) ends the flight.
#[cfg(feature = "joystick")]
pub struct GilrsInput {
    gilrs: gilrs::Gilrs,
    period: std::time::Duration,
    last: std::time::Instant,
}

#[cfg(feature = "joystick")]
impl GilrsInput {
    pub fn new(dt: f64) -> Result<Self, String> {
        let gilrs = gilrs::Gilrs::new().map_err(|e| format!("no gamepad support: {e}"))?;
        Ok(GilrsInput {
            gilrs,
            period: std::time::Duration::from_secs_f64(dt),
            last: std::time::Instant::now(),
        })
    }
}

#[cfg(feature = "joystick")]
impl InputSource for GilrsInput {
    fn next_sample(&mut self) -> Option<StickSample> {
        use gilrs::{Axis, Button};
        let elapsed = self.last.elapsed();
        if elapsed < self.period {
            std::thread::sleep(self.period - elapsed);
        }
        self.last = std::time::Instant::now();
        while self.gilrs.next_event().is_some() {}
        let (_, pad) = self.gilrs.gamepads().next()?;
        Some(StickSample {
            axes: [
                pad.value(Axis::LeftStickX) as f64,
                pad.value(Axis::LeftStickY) as f64,
                pad.value(Axis::RightStickY) as f64,
            ],
            stop: pad.is_pressed(Button::South),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_scripted_flight_is_recorded_in_the_dataset_format() {
        let rec = JoystickRecorder::new(CollectSettings {
            dim: 2,
            ..CollectSettings::default()
        });
        // Full right for 20 periods, a dead-zone wobble, up for 10, then stop.
        let mut script = vec![
            StickSample {
                axes: [1.0, 0.0, 0.0],
                stop: false
            };
            20
        ];
        script.extend(vec![
            StickSample {
                axes: [0.05, -0.05, 0.0],
                stop: false
            };
            5
        ]);
        script.extend(vec![
            StickSample {
                axes: [0.0, 0.5, 0.0],
                stop: false
            };
            10
        ]);
        script.push(StickSample {
            axes: [1.0, 1.0, 0.0],
            stop: true,
        });
        let e = rec.record(&mut ScriptedInput::new(script), &[1.0, 1.0], &[9.0, 9.0]);
        assert_eq!(e.steps(), 35);
        let end = &e.positions[35 * 2..];
        // Full deflection flies at the speed cap (0.95 u_max), half deflection at half.
        assert!((end[0] - 2.9).abs() < 1e-12 && (end[1] - 1.5).abs() < 1e-12, "{end:?}");
        assert!(e.controls.iter().all(|u| u.abs() <= 1.0));
        let ds = rec.dataset(vec![e]);
        let dir = std::env::temp_dir().join(format!("petrel-joy-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        ds.save(&dir.join("j.bin")).unwrap();
        let back = Dataset::load(&dir.join("j.bin")).unwrap();
        assert_eq!(back.header.source, "joystick");
        assert_eq!(back, ds);
    }
}
