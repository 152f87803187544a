//! Noise schedules of the DDPM (DESIGN §1: K = 20 steps, cosine schedule).
//! A schedule is a small trait; the cosine one follows Nichol & Dhariwal
//! (2021): `alpha_bar(t) = cos^2(((t/K + s) / (1 + s)) * pi/2)`, `s = 0.008`,
//! `beta_t = min(1 - alpha_bar(t) / alpha_bar(t-1), max_beta)`.
//! A reverse step's update is a method of [`ReverseStep`] (candle's
//! `DDIMScheduler::step`): the clean estimate, the DDPM posterior mean, the
//! DDIM update and the posterior noise.

use serde::{Deserialize, Serialize};

/// Per-step quantities of a discrete noise schedule, indexed `i = 1..=K`
/// (index 0 of each vector is step 1).
pub trait NoiseSchedule {
    fn steps(&self) -> usize;
    fn beta(&self, i: usize) -> f64;
    fn alpha_bar(&self, i: usize) -> f64;
    fn alpha(&self, i: usize) -> f64 {
        1.0 - self.beta(i)
    }
    /// `alpha_bar` of step `i - 1` (1 for `i = 1`).
    fn alpha_bar_prev(&self, i: usize) -> f64 {
        if i <= 1 {
            1.0
        } else {
            self.alpha_bar(i - 1)
        }
    }
    /// The variance of the posterior `q(x_{i-1} | x_i, x_0)`:
    /// `beta~_i = (1 - alpha_bar_{i-1}) / (1 - alpha_bar_i) * beta_i`.
    fn posterior_variance(&self, i: usize) -> f64 {
        (1.0 - self.alpha_bar_prev(i)) / (1.0 - self.alpha_bar(i)) * self.beta(i)
    }
}

/// The sampler of the reverse process.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Sampler {
    /// Ancestral DDPM: the posterior mean of `q(x_{i-1} | x_i, x0)` plus its noise.
    Ddpm,
    /// Deterministic DDIM (eta = 0).
    Ddim,
}

/// The coefficients of reverse step `i` of a schedule.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReverseStep {
    pub i: usize,
    pub alpha_bar: f64,
    pub alpha_bar_prev: f64,
    pub beta: f64,
}

impl ReverseStep {
    pub fn new(schedule: &impl NoiseSchedule, i: usize) -> Self {
        ReverseStep {
            i,
            alpha_bar: schedule.alpha_bar(i),
            alpha_bar_prev: schedule.alpha_bar_prev(i),
            beta: schedule.beta(i),
        }
    }

    /// The clean estimate `x0 = (x_i - sqrt(1 - alpha_bar) eps) / sqrt(alpha_bar)`,
    /// clipped to `[-clip, clip]` (Diffuser's `clip_denoised`).
    pub fn x0_estimate(&self, x: &[f32], eps: &[f32], clip: f64) -> Vec<f32> {
        let ab = self.alpha_bar;
        x.iter()
            .zip(eps)
            .map(|(&xi, &ei)| ((xi as f64 - (1.0 - ab).sqrt() * ei as f64) / ab.sqrt()).clamp(-clip, clip) as f32)
            .collect()
    }

    /// The mean of the posterior `q(x_{i-1} | x_i, x0)` (DDPM).
    pub fn posterior_mean(&self, x: &[f32], x0: &[f32]) -> Vec<f32> {
        let (ab, ab_prev, beta) = (self.alpha_bar, self.alpha_bar_prev, self.beta);
        let alpha = 1.0 - beta;
        let c1 = ab_prev.sqrt() * beta / (1.0 - ab);
        let c2 = alpha.sqrt() * (1.0 - ab_prev) / (1.0 - ab);
        x.iter()
            .zip(x0)
            .map(|(&xi, &x0i)| (c1 * x0i as f64 + c2 * xi as f64) as f32)
            .collect()
    }

    /// The deterministic DDIM update `sqrt(alpha_bar_prev) x0 + sqrt(1 - alpha_bar_prev) eps`.
    pub fn ddim_update(&self, x0: &[f32], eps: &[f32]) -> Vec<f32> {
        let ab_prev = self.alpha_bar_prev;
        x0.iter()
            .zip(eps)
            .map(|(&x0i, &ei)| (ab_prev.sqrt() * x0i as f64 + (1.0 - ab_prev).sqrt() * ei as f64) as f32)
            .collect()
    }

    /// `beta~_i`, as [`NoiseSchedule::posterior_variance`].
    pub fn posterior_variance(&self) -> f64 {
        (1.0 - self.alpha_bar_prev) / (1.0 - self.alpha_bar) * self.beta
    }
}

impl Sampler {
    /// `x_{i-1}` before its noise, from `x_i`, the predicted noise and the clean estimate.
    pub fn update(self, step: &ReverseStep, x: &[f32], eps: &[f32], x0: &[f32]) -> Vec<f32> {
        match self {
            Sampler::Ddpm => step.posterior_mean(x, x0),
            Sampler::Ddim => step.ddim_update(x0, eps),
        }
    }

    /// The standard deviation of the noise added at `step` (none at the
    /// last step and for DDIM), `noise_scale` times the posterior's.
    pub fn noise_std(self, step: &ReverseStep, noise_scale: f64) -> f64 {
        if step.i > 1 && self == Sampler::Ddpm {
            noise_scale * step.posterior_variance().sqrt()
        } else {
            0.0
        }
    }
}

/// The cosine schedule.
#[derive(Clone, Debug, PartialEq)]
pub struct CosineSchedule {
    betas: Vec<f64>,
    alpha_bars: Vec<f64>,
}

impl CosineSchedule {
    pub const OFFSET: f64 = 0.008;
    pub const MAX_BETA: f64 = 0.999;

    pub fn new(steps: usize) -> Self {
        assert!(steps > 0, "a schedule needs at least one step");
        let f = |t: f64| {
            let x = (t / steps as f64 + Self::OFFSET) / (1.0 + Self::OFFSET) * std::f64::consts::FRAC_PI_2;
            x.cos().powi(2)
        };
        let mut betas = Vec::with_capacity(steps);
        let mut alpha_bars = Vec::with_capacity(steps);
        let mut ab = 1.0;
        for i in 1..=steps {
            // Floating-point ratio: an integer division here once zeroed every beta.
            let beta = (1.0 - f(i as f64) / f((i - 1) as f64)).min(Self::MAX_BETA);
            ab *= 1.0 - beta;
            betas.push(beta);
            alpha_bars.push(ab);
        }
        CosineSchedule { betas, alpha_bars }
    }
}

impl NoiseSchedule for CosineSchedule {
    fn steps(&self) -> usize {
        self.betas.len()
    }
    fn beta(&self, i: usize) -> f64 {
        self.betas[i - 1]
    }
    fn alpha_bar(&self, i: usize) -> f64 {
        self.alpha_bars[i - 1]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reference values computed independently (Python's `math`, the formula
    /// of Nichol & Dhariwal, K = 20, s = 0.008, clipped at 0.999).
    const BETAS_K20: [f64; 20] = [
        0.007992721315781437,
        0.020074995414009256,
        0.032253853428528156,
        0.044680915570042945,
        0.05752021666678275,
        0.07095724585810192,
        0.08521043747790868,
        0.10054671772825785,
        0.11730361423782454,
        0.13592206548926078,
        0.15699708374585986,
        0.18135922594676013,
        0.21021152855810732,
        0.2453715412277021,
        0.28972501301519926,
        0.3481372273538581,
        0.4294339419039337,
        0.5510237080007983,
        0.7484760913658057,
        0.999,
    ];

    #[test]
    fn cosine_betas_match_reference_values() {
        let s = CosineSchedule::new(20);
        for (i, b) in BETAS_K20.iter().enumerate() {
            assert!(
                (s.beta(i + 1) - b).abs() < 1e-12,
                "beta_{} = {} vs {b}",
                i + 1,
                s.beta(i + 1)
            );
        }
    }

    #[test]
    fn alpha_bar_decreases_to_nearly_zero_and_no_beta_vanishes() {
        let s = CosineSchedule::new(20);
        // The clipped last beta leaves alpha_bar_K = 6.06e-6 (Python reference).
        assert!(s.alpha_bar(1) < 1.0 && (s.alpha_bar(20) - 6.059_644_621_451_172e-6).abs() < 1e-15);
        for i in 2..=20 {
            assert!(s.alpha_bar(i) < s.alpha_bar(i - 1));
            assert!(s.beta(i) > 1e-3);
        }
        // alpha_bar is the running product of (1 - beta).
        let prod: f64 = (1..=20).map(|i| 1.0 - s.beta(i)).product();
        assert!((prod - s.alpha_bar(20)).abs() < 1e-15);
        assert!((s.posterior_variance(1)).abs() < 1e-15);
    }

    #[test]
    fn reverse_steps_match_the_schedule_and_invert_the_forward_process() {
        let s = CosineSchedule::new(20);
        for i in [1, 7, 20] {
            let step = ReverseStep::new(&s, i);
            assert_eq!(step.posterior_variance(), s.posterior_variance(i));
            // x_i built from a known x0 and eps gives back x0 (unclipped).
            let (x0, eps) = ([0.5f32, -1.25, 2.0], [0.3f32, -0.7, 1.1]);
            let x: Vec<f32> = x0
                .iter()
                .zip(&eps)
                .map(|(a, e)| (step.alpha_bar.sqrt() * *a as f64 + (1.0 - step.alpha_bar).sqrt() * *e as f64) as f32)
                .collect();
            if i < 20 {
                for (a, b) in step.x0_estimate(&x, &eps, 10.0).iter().zip(&x0) {
                    assert!((a - b).abs() < 1e-3, "step {i}: {a} vs {b}");
                }
            }
            // DDIM adds no noise; the DDPM update is finite.
            let ones = [1.0f32; 3];
            assert_eq!(Sampler::Ddim.noise_std(&step, 1.0), 0.0);
            let m = Sampler::Ddpm.update(&step, &ones, &ones, &ones);
            assert!(m.iter().all(|v| v.is_finite()));
        }
        assert_eq!(Sampler::Ddpm.noise_std(&ReverseStep::new(&s, 1), 1.0), 0.0);
        assert!(Sampler::Ddpm.noise_std(&ReverseStep::new(&s, 2), 1.0) > 0.0);
    }
}
