//! The edge controller's logic (the drone's binary wraps it, and `petrel eval`
//! flies every trial through it): track the latest plan at the control rate,
//! brake to a hover when the plan is stale or absent, and pass every command
//! through a last-resort CBF safety filter on the latest obstacle forecast,
//! with the scenario's safety margin.
//!
//! A plan the planner marked unsafe is still tracked, through the filter:
//! the planner's unsafe plan is its least-violating, evasive one, and among
//! moving obstacles braking to a hover is not safe (an obstacle on a collision
//! course keeps coming). The filter, not the hover, is what keeps the margin
//! then: with the obstacles' forecast velocity in its condition, it backs the
//! drone away from an approaching obstacle.
//!
//! The filter keeps the discrete-time CBF condition of each obstacle's
//! clearance, `d_j(p + dt u) >= (1 - gamma) d_j(p)`, linearised in `u`:
//! `n_j . u >= -gamma d_j(p) / dt`, by projecting the command onto those
//! half-spaces (cyclic projections, then the per-axis bound). It is a filter,
//! not a planner: it only removes the part of a command that closes on an obstacle.

use crate::geometry::{dist, dot, norm};
use crate::prediction::ObstacleForecast;
use crate::settings::{check, non_negative, positive, SettingsError};
use crate::sim::{lag_response, lag_step};
use crate::trajectory::Trajectory;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EdgeSettings {
    /// A plan older than this (s) is stale: brake.
    pub stale_after: f64,
    pub dt: f64,
    pub u_max: f64,
    pub robot_radius: f64,
    /// Clearance kept by the filter beyond contact (m): the mission's safety
    /// margin ([`EdgeSettings::for_mission`]).
    pub filter_margin: f64,
    /// Added to `filter_margin` for an obstacle that moves (forecast speed
    /// above 0.05 m/s), for the motion between control steps the linearised
    /// condition does not see (as the planners' `margins.extra`).
    pub moving_extra: f64,
    /// The forecast's position uncertainty enters the clearance as
    /// `min(uncertainty_cap, uncertainty_sigmas * sigma)`, as in the
    /// planners' margins ([`crate::problem::MarginSettings`]): the filter
    /// keeps what the plan keeps, and a forecast moved on past lost ones
    /// (its sigma grown) is trusted less.
    pub uncertainty_sigmas: f64,
    pub uncertainty_cap: f64,
    pub gamma: f64,
    /// Deceleration used to brake to a hover (m/s^2).
    pub brake: f64,
    /// The wind observer (0: off, as for a calm mission): each measured
    /// position is compared with where the commands flown since the last
    /// one put the drone (through the velocity response of time constant
    /// `tau`), the difference over the period is the wind, smoothed with
    /// this gain in (0, 1], and subtracted from every command (the ground
    /// velocity then is the plan's). [`EdgeSettings::for_mission`] turns it
    /// on at 0.5 when the mission declares wind.
    pub wind_gain: f64,
    /// The vehicle's velocity time constant the observer models (s).
    pub tau: f64,
}

impl EdgeSettings {
    /// Every field in its range (a typed error naming the first that is not).
    pub fn validate(&self) -> Result<(), SettingsError> {
        positive("stale_after", self.stale_after)?;
        positive("dt", self.dt)?;
        positive("u_max", self.u_max)?;
        non_negative("robot_radius", self.robot_radius)?;
        non_negative("filter_margin", self.filter_margin)?;
        non_negative("moving_extra", self.moving_extra)?;
        non_negative("uncertainty_sigmas", self.uncertainty_sigmas)?;
        non_negative("uncertainty_cap", self.uncertainty_cap)?;
        check(self.gamma > 0.0 && self.gamma <= 1.0, "gamma", self.gamma, "in (0, 1]")?;
        positive("brake", self.brake)?;
        check(
            (0.0..=1.0).contains(&self.wind_gain),
            "wind_gain",
            self.wind_gain,
            "in [0, 1]",
        )?;
        non_negative("tau", self.tau)
    }
}

impl EdgeSettings {
    /// The defaults with the mission's period, bound, radius and safety margin.
    pub fn for_mission(m: &crate::problem::MissionSpec) -> Self {
        EdgeSettings {
            dt: m.dt,
            u_max: m.u_max,
            robot_radius: m.robot_radius,
            filter_margin: m.safety_margin,
            wind_gain: if m.wind > 0.0 || m.gust > 0.0 { 0.5 } else { 0.0 },
            tau: m.tau,
            ..EdgeSettings::default()
        }
    }
}

impl Default for EdgeSettings {
    fn default() -> Self {
        EdgeSettings {
            stale_after: 0.3,
            dt: 0.1,
            u_max: 1.0,
            robot_radius: 0.2,
            filter_margin: 0.1,
            moving_extra: 0.02,
            uncertainty_sigmas: 2.0,
            uncertainty_cap: 0.25,
            gamma: 0.5,
            brake: 3.0,
            wind_gain: 0.0,
            tau: 0.0,
        }
    }
}

/// The velocity `u` braked toward a hover over `dt` at `deceleration`
/// (m/s^2), each axis on its own, stopping at zero.
pub fn braked(u: &[f64], deceleration: f64, dt: f64) -> Vec<f64> {
    let step = deceleration * dt;
    u.iter()
        .map(|v| if v.abs() <= step { 0.0 } else { v - step * v.signum() })
        .collect()
}

/// Why the command is what it is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CommandReason {
    Tracking,
    NoPlan,
    Stale,
    /// Tracking a plan the planner marked unsafe (its least-violating one),
    /// through the filter.
    Unsafe,
    /// Tracking, but the safety filter changed the command.
    Filtered,
}

#[derive(Clone, Debug)]
struct Held {
    plan: Trajectory,
    received: f64,
    safe: bool,
}

/// The wind observer's state: the last measured position and when, the
/// command in effect then and those sent since (time, command), the
/// modelled velocity response, and the wind estimate.
#[derive(Clone, Debug)]
struct WindObserver {
    measured: Option<(f64, Vec<f64>)>,
    active: Vec<f64>,
    sent: Vec<(f64, Vec<f64>)>,
    velocity: Vec<f64>,
    wind: Vec<f64>,
}

pub struct EdgeController {
    pub settings: EdgeSettings,
    held: Option<Held>,
    last_command: Vec<f64>,
    observer: WindObserver,
}

impl EdgeController {
    pub fn new(settings: EdgeSettings, dim: usize) -> Self {
        EdgeController {
            settings,
            held: None,
            last_command: vec![0.0; dim],
            observer: WindObserver {
                measured: None,
                active: vec![0.0; dim],
                sent: Vec::new(),
                velocity: vec![0.0; dim],
                wind: vec![0.0; dim],
            },
        }
    }

    /// The wind the observer estimates (m/s; zeros when it is off).
    pub fn wind(&self) -> &[f64] {
        &self.observer.wind
    }

    /// A measured position at `now`, for the wind observer (once per
    /// control period, before that period's commands; ignored when the
    /// observer is off or the position is not finite).
    pub fn measured(&mut self, now: f64, position: &[f64]) {
        let (gain, tau) = (self.settings.wind_gain, self.settings.tau);
        let o = &mut self.observer;
        if gain == 0.0 || !now.is_finite() || position.len() != o.wind.len() || !position.iter().all(|x| x.is_finite())
        {
            return;
        }
        if let Some((t0, p0)) = &o.measured {
            let span = now - t0;
            if span > 1e-9 {
                // Where the commands flown since put the drone: each piece
                // through the first-order response, exactly.
                let mut moved = vec![0.0; p0.len()];
                let mut from = *t0;
                let mut u = o.active.clone();
                let pieces = o.sent.iter().map(|(t, c)| (t.clamp(*t0, now), c.clone()));
                for (until, next) in pieces.chain(std::iter::once((now, Vec::new()))) {
                    let h = until - from;
                    if h > 0.0 {
                        let lag = lag_response(tau, h);
                        for a in 0..moved.len() {
                            let (step, v) = lag_step(lag, tau, u[a], o.velocity[a], h);
                            moved[a] += step;
                            o.velocity[a] = v;
                        }
                        from = until;
                    }
                    if !next.is_empty() {
                        u = next;
                    }
                }
                o.active = u;
                for a in 0..moved.len() {
                    let seen = (position[a] - p0[a] - moved[a]) / span;
                    o.wind[a] += gain * (seen - o.wind[a]);
                }
            }
        }
        o.sent.clear();
        o.measured = Some((now, position.to_vec()));
    }

    /// A new plan received at `now`.
    pub fn set_plan(&mut self, plan: Trajectory, safe: bool, now: f64) {
        self.held = Some(Held {
            plan,
            received: now,
            safe,
        });
    }

    /// The command at `now` from `position`, and why.
    pub fn command(
        &mut self,
        now: f64,
        position: &[f64],
        forecast: Option<&ObstacleForecast>,
    ) -> (Vec<f64>, CommandReason) {
        let s = &self.settings;
        let (desired, reason) = match &self.held {
            None => (None, CommandReason::NoPlan),
            Some(h) if now - h.received > s.stale_after => (None, CommandReason::Stale),
            Some(h) => {
                // The plan's control for the step we are in (a hair of
                // tolerance: `now` is often the plan's own time plus k dt).
                let k = (((now - h.received) / h.plan.dt + 1e-9).floor().max(0.0) as usize).min(h.plan.horizon - 1);
                let reason = if h.safe {
                    CommandReason::Tracking
                } else {
                    CommandReason::Unsafe
                };
                (Some(h.plan.control(k).to_vec()), reason)
            }
        };
        let u = match desired {
            Some(u) => u,
            // Brake toward a hover at the bounded deceleration.
            None => braked(&self.last_command, s.brake, s.dt),
        };
        let filtered = match forecast {
            Some(f) => self.safety_filter(position, &u, f),
            None => u.clone(),
        };
        let changed = filtered.iter().zip(&u).any(|(a, b)| (a - b).abs() > 1e-9);
        let reason = if reason == CommandReason::Tracking && changed {
            CommandReason::Filtered
        } else {
            reason
        };
        self.last_command = filtered.clone();
        if self.settings.wind_gain > 0.0 {
            // The wind observed, taken off: the ground velocity is the
            // (filtered) plan's, within the bound.
            let u_max = self.settings.u_max;
            let sent: Vec<f64> = filtered
                .iter()
                .zip(&self.observer.wind)
                .map(|(u, w)| (u - w).clamp(-u_max, u_max))
                .collect();
            self.observer.sent.push((now, sent.clone()));
            return (sent, reason);
        }
        (filtered, reason)
    }

    /// The last-resort CBF filter (see the module docs).
    pub fn safety_filter(&self, p: &[f64], u: &[f64], f: &ObstacleForecast) -> Vec<f64> {
        let s = &self.settings;
        let dim = p.len();
        let mut v: Vec<f64> = u.iter().map(|x| x.clamp(-s.u_max, s.u_max)).collect();
        if f.dim != dim {
            return v;
        }
        // Half-spaces n . v >= b, relative to the obstacles' predicted motion.
        let rows: Vec<(Vec<f64>, f64)> = f
            .obstacles
            .iter()
            .filter_map(|o| {
                let c0 = &o.centers[..dim];
                let c1 = if o.centers.len() >= 2 * dim {
                    &o.centers[dim..2 * dim]
                } else {
                    c0
                };
                let r = dist(p, c0).max(1e-9);
                let n: Vec<f64> = p.iter().zip(c0).map(|(a, b)| (a - b) / r).collect();
                let vo: Vec<f64> = c1.iter().zip(c0).map(|(a, b)| (a - b) / f.dt).collect();
                let extra = if norm(&vo) > 0.05 { s.moving_extra } else { 0.0 };
                let sigma = o.sigma.first().copied().filter(|x| x.is_finite()).unwrap_or(0.0);
                let unc = (s.uncertainty_sigmas * sigma).min(s.uncertainty_cap);
                let d = r - (s.robot_radius + o.radius + s.filter_margin + extra + unc);
                // d(p + dt v) ~ d + dt n.(v - vo) >= (1 - gamma) d
                let b = dot(&n, &vo) - s.gamma * d / s.dt;
                (d < 2.0).then_some((n, b))
            })
            .collect();
        for _ in 0..20 {
            let mut worst = 0.0;
            for (n, b) in &rows {
                let g = dot(n, &v) - b;
                if g < 0.0 {
                    worst = f64::min(worst, g);
                    for a in 0..dim {
                        v[a] -= g * n[a];
                    }
                }
            }
            for x in v.iter_mut() {
                *x = x.clamp(-s.u_max, s.u_max);
            }
            if worst > -1e-9 {
                break;
            }
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::prediction::PredictedObstacle;

    fn forecast(center: Vec<f64>) -> ObstacleForecast {
        ObstacleForecast {
            dim: 2,
            horizon: 1,
            dt: 0.1,
            obstacles: vec![PredictedObstacle {
                id: 0,
                radius: 0.5,
                centers: [center.clone(), center].concat(),
                sigma: vec![0.0; 2],
            }],
        }
    }

    fn plan() -> Trajectory {
        Trajectory::from_controls(&[0.0, 0.0], [1.0, 0.0].repeat(10), 0.1)
    }

    #[test]
    fn tracks_then_brakes_when_stale_unsafe_or_absent() {
        let mut e = EdgeController::new(EdgeSettings::default(), 2);
        assert_eq!(e.command(0.0, &[0.0, 0.0], None).1, CommandReason::NoPlan);
        e.set_plan(plan(), true, 1.0);
        let (u, r) = e.command(1.05, &[0.0, 0.0], None);
        assert_eq!((u, r), (vec![1.0, 0.0], CommandReason::Tracking));
        // Past the limit the edge brakes, and reaches a hover.
        let (u, r) = e.command(1.31, &[0.1, 0.0], None);
        assert_eq!(r, CommandReason::Stale);
        assert!(u[0] < 1.0 && u[0] >= 0.0);
        let mut last = u;
        for k in 0..5 {
            last = e.command(1.4 + 0.1 * k as f64, &[0.1, 0.0], None).0;
        }
        assert_eq!(last, vec![0.0, 0.0]);
        e.set_plan(plan(), false, 2.0);
        assert_eq!(e.command(2.0, &[0.0, 0.0], None).1, CommandReason::Unsafe);
    }

    #[test]
    fn the_filter_stops_a_command_into_an_obstacle_but_passes_a_safe_one() {
        let mut e = EdgeController::new(EdgeSettings::default(), 2);
        // 0.9 m from the centre: clearance 0.9 - 0.8 = 0.1.
        let f = forecast(vec![0.9, 0.0]);
        e.set_plan(plan(), true, 0.0);
        let (u, r) = e.command(0.0, &[0.0, 0.0], Some(&f));
        assert_eq!(r, CommandReason::Filtered);
        // The next clearance keeps the CBF condition: d' >= (1 - gamma) d.
        let p1 = [0.1 * u[0], 0.1 * u[1]];
        let d0 = 0.9 - 0.8;
        let d1 = dist(&p1, &[0.9, 0.0]) - 0.8;
        assert!(d1 >= (1.0 - 0.5) * d0 - 1e-6, "{d1}");
        // Moving away is untouched.
        let away = e.safety_filter(&[0.0, 0.0], &[-1.0, 0.3], &f);
        assert_eq!(away, vec![-1.0, 0.3]);
    }

    #[test]
    fn an_uncertain_forecast_widens_the_clearance_the_filter_keeps() {
        let e = EdgeController::new(EdgeSettings::default(), 2);
        // 1.0 m from the centre, static: clearance 0.2 beyond the 0.8 kept;
        // 1 m/s toward it closes 0.1 per step, within gamma d = 0.1.
        let mut f = forecast(vec![1.0, 0.0]);
        assert_eq!(e.safety_filter(&[0.0, 0.0], &[1.0, 0.0], &f), vec![1.0, 0.0]);
        // sigma 0.05 m: 2 sigma more kept (d = 0.1), so the same command
        // is cut to gamma d / dt = 0.5 m/s.
        f.obstacles[0].sigma = vec![0.05; 2];
        let u = e.safety_filter(&[0.0, 0.0], &[1.0, 0.0], &f);
        assert!((u[0] - 0.5).abs() < 1e-9, "{u:?}");
        // A sigma past the cap counts as the cap (0.25): the drone inside
        // it is backed away.
        f.obstacles[0].sigma = vec![1.0; 2];
        let u = e.safety_filter(&[0.0, 0.0], &[0.0, 0.0], &f);
        assert!((u[0] + 0.25).abs() < 1e-9, "{u:?}");
    }

    /// `static` with the 0.15 s lag, a mean wind of `wind` m/s across the
    /// track (+y) and gusts of `gust` m/s, long enough for any flight here.
    fn windy_static(wind: f64, gust: f64) -> crate::scenario::Scenario {
        let t = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../scenarios/static.toml")).unwrap();
        let t = t
            .replace("u_max = 1.0", "u_max = 1.0\ntau = 0.15")
            .replace("max_steps = 250", "max_steps = 5000")
            + &format!("\n[disturbance]\nwind_mean = [0.0, {wind}]\ngust = {gust}\n");
        crate::scenario::Scenario::parse(&t, "windy.toml").unwrap()
    }

    /// `static` with lag and wind: a drone told to fly 1 m/s along x for
    /// 3 s, through the edge with its wind observer on or off; the drift
    /// across the track at the end, and the edge.
    fn fly_in_wind(gain: f64, gust: f64) -> (Vec<f64>, EdgeController) {
        use crate::problem::MissionSpec;
        use crate::sim::Simulator;
        let sc = windy_static(0.3, gust);
        let mission = MissionSpec::from(&sc);
        let mut settings = EdgeSettings::for_mission(&mission);
        assert_eq!((settings.wind_gain, settings.tau), (0.5, 0.15));
        settings.wind_gain = gain;
        let mut edge = EdgeController::new(settings, 2);
        let mut sim = Simulator::new(&sc, 0, 0);
        let y0 = sim.drone_position()[1];
        let mut drift = Vec::new();
        edge.set_plan(
            Trajectory::from_controls(sim.drone_position(), [1.0, 0.0].repeat(40), 0.1),
            true,
            0.0,
        );
        for _ in 0..30 {
            let (t, p) = (sim.time(), sim.drone_position().to_vec());
            edge.measured(t, &p);
            let (u, _) = edge.command(t, &p, None);
            assert!(u.iter().all(|x| x.abs() <= 1.0), "{u:?}");
            sim.step(&u);
            drift.push(sim.drone_position()[1] - y0);
        }
        (drift, edge)
    }

    #[test]
    fn the_wind_observer_takes_off_the_wind_it_measures() {
        // Off: 3 s of 0.3 m/s carries the drone 0.9 m across its track.
        let (off, _) = fly_in_wind(0.0, 0.0);
        assert!((off[29] - 0.9).abs() < 1e-9, "{off:?}");
        // On: the wind is measured after the first period (through the
        // lag's model, exactly here) and flown against. While the estimate
        // converges (gain 0.5: dt w / 0.5 = 0.06 m) and the correction
        // comes through the 0.15 s lag (~tau w = 0.045 m) the drone drifts
        // about 0.1 m; then it holds its track.
        let (on, edge) = fly_in_wind(0.5, 0.0);
        assert!(on[29].abs() < 0.12, "{on:?}");
        assert!((on[29] - on[19]).abs() < 1e-3, "still drifting: {on:?}");
        assert!(
            (edge.wind()[1] - 0.3).abs() < 1e-6 && edge.wind()[0].abs() < 1e-6,
            "{:?}",
            edge.wind()
        );
        // With 0.2 m/s gusts (2 s correlation) the estimate follows them:
        // the last second drifts by a few centimetres, where off it is
        // 0.3 m +- the gusts.
        let (gusty, _) = fly_in_wind(0.5, 0.2);
        let (gusty_off, _) = fly_in_wind(0.0, 0.2);
        let last = |d: &[f64]| (d[29] - d[19]).abs();
        assert!(
            last(&gusty) < 0.06 && last(&gusty) < 0.25 * last(&gusty_off),
            "{gusty:?} {gusty_off:?}"
        );
        assert!(gusty[29].abs() < 0.2, "{gusty:?}");
        // A calm mission leaves it off.
        let calm = crate::scenario::Scenario::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../../scenarios/static.toml"))
            .unwrap();
        let s = EdgeSettings::for_mission(&crate::problem::MissionSpec::from(&calm));
        assert_eq!(s.wind_gain, 0.0);
    }

    #[test]
    fn with_the_observer_a_period_of_realistic_wind_stays_within_the_planners_allowance() {
        // Realistic wind (0.2 m/s mean across the track, 0.2 m/s gusts of
        // 2 s, the 0.15 s lag): 20 flights of 30 s along a plan at 0.3 m/s;
        // the drone's deviation across its plan over each period against
        // the share of `dt (wind + 2 gust)` the planners' margins keep
        // (`MarginSettings::wind_share`). Measured here at gain 0.5: max
        // 0.030 m, p99 0.022 m; without the observer max 0.085, p99 0.063
        // (the whole 0.06 m would not do).
        use crate::problem::{MarginSettings, MissionSpec};
        use crate::sim::Simulator;
        let sc = windy_static(0.2, 0.2);
        let mission = MissionSpec::from(&sc);
        let m = MarginSettings::default();
        let allowance = m.wind_share * mission.dt * (mission.wind + m.gust_sigmas * mission.gust);
        let worst = |gain: f64| {
            let mut settings = EdgeSettings::for_mission(&mission);
            settings.wind_gain = gain;
            let mut worst = 0.0f64;
            for seed in 0..20 {
                let mut edge = EdgeController::new(settings.clone(), 2);
                let mut sim = Simulator::new(&sc, seed, 0);
                edge.set_plan(
                    Trajectory::from_controls(sim.drone_position(), [0.3, 0.0].repeat(400), 0.1),
                    true,
                    0.0,
                );
                for k in 0..300 {
                    let (t, p) = (sim.time(), sim.drone_position().to_vec());
                    edge.measured(t, &p);
                    let (u, _) = edge.command(t, &p, None);
                    sim.step(&u);
                    if k > 20 {
                        worst = worst.max((sim.drone_position()[1] - p[1]).abs());
                    }
                }
            }
            worst
        };
        let (on, off) = (worst(0.5), worst(0.0));
        assert!(on <= allowance, "{on} against {allowance}");
        assert!(
            off > allowance,
            "without the observer {off}: the share would not be needed"
        );
    }
}
