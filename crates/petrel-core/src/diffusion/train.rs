//! Training of the denoiser: epsilon prediction (DDPM) on random windows of
//! the expert episodes, the in-painted current position masked out of the
//! loss. Reproducible from its seed (seeded initialisation and batches).

use super::frame::{episode_window, Layout, Normalizer};
use super::model::{step_embedding, DenoiserConfig, DiffusionModel, ModelError, ModelManifest, MANIFEST_FORMAT};
use super::schedule::{CosineSchedule, NoiseSchedule};
use crate::collect::Dataset;
use candle_core::Tensor;
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Training settings with their defaults.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainSettings {
    pub seed: u64,
    pub steps: usize,
    pub batch: usize,
    pub lr: f64,
    pub lr_min: f64,
    pub weight_decay: f64,
    pub warmup: usize,
    pub validation_fraction: f64,
    pub horizon: usize,
    pub diffusion_steps: usize,
    pub width: usize,
    pub blocks: usize,
    pub embed: usize,
    /// Conditioning goals are divided by this (m).
    pub cond_scale: f64,
}

impl Default for TrainSettings {
    fn default() -> Self {
        TrainSettings {
            seed: 0,
            steps: 12_000,
            batch: 256,
            lr: 1e-3,
            lr_min: 2e-5,
            weight_decay: 1e-4,
            warmup: 300,
            validation_fraction: 0.05,
            horizon: 32,
            diffusion_steps: 20,
            width: 192,
            blocks: 3,
            embed: 32,
            cond_scale: 10.0,
        }
    }
}

/// Progress of a training run.
#[derive(Clone, Copy, Debug)]
pub struct TrainProgress {
    pub step: usize,
    pub loss: f64,
    pub validation: Option<f64>,
}

/// A batch of training tensors.
struct Batch {
    x: Tensor,
    t: Tensor,
    cond: Tensor,
    eps: Tensor,
    mask: Tensor,
}

struct Sampler<'a> {
    episodes: Vec<&'a crate::collect::Episode>,
    layout: Layout,
    norm: &'a Normalizer,
    schedule: &'a CosineSchedule,
    embed: usize,
}

impl<'a> Sampler<'a> {
    fn clone_config(&self) -> Sampler<'a> {
        Sampler {
            episodes: Vec::new(),
            layout: self.layout,
            norm: self.norm,
            schedule: self.schedule,
            embed: self.embed,
        }
    }

    fn batch(&self, rng: &mut ChaCha8Rng, n: usize) -> candle_core::Result<Batch> {
        let d = self.layout.len();
        let c = self.layout.cond_len();
        let (mut xs, mut ts, mut cs, mut es, mut ms) = (
            Vec::with_capacity(n * d),
            Vec::with_capacity(n * self.embed),
            Vec::with_capacity(n * c),
            Vec::with_capacity(n * d),
            Vec::with_capacity(n * d),
        );
        let mut x0 = vec![0.0; d];
        let mut cond = vec![0.0; c];
        let inpaint = self.layout.inpainted();
        for _ in 0..n {
            let e = self.episodes[rng.random_range(0..self.episodes.len())];
            let t = rng.random_range(0..e.steps());
            episode_window(e, t, self.layout, &mut x0, &mut cond);
            self.norm.normalize(&mut x0);
            let i = rng.random_range(1..=self.schedule.steps());
            let ab = self.schedule.alpha_bar(i);
            for (j, x) in x0.iter().enumerate() {
                let z: f64 = StandardNormal.sample(rng);
                let known = inpaint.contains(&j);
                let xi = if known {
                    *x
                } else {
                    ab.sqrt() * x + (1.0 - ab).sqrt() * z
                };
                xs.push(xi as f32);
                es.push(if known { 0.0 } else { z as f32 });
                ms.push(if known { 0.0f32 } else { 1.0 });
            }
            step_embedding(i, self.embed, &mut ts);
            cs.extend(cond.iter().map(|v| (v / self.norm.cond_scale) as f32));
        }
        let dev = candle_core::Device::Cpu;
        Ok(Batch {
            x: Tensor::from_vec(xs, (n, d), &dev)?,
            t: Tensor::from_vec(ts, (n, self.embed), &dev)?,
            cond: Tensor::from_vec(cs, (n, c), &dev)?,
            eps: Tensor::from_vec(es, (n, d), &dev)?,
            mask: Tensor::from_vec(ms, (n, d), &dev)?,
        })
    }
}

fn masked_mse(pred: &Tensor, b: &Batch) -> candle_core::Result<Tensor> {
    let diff = ((pred - &b.eps)? * &b.mask)?;
    let num = diff.sqr()?.sum_all()?;
    let den = b.mask.sum_all()?;
    num / den
}

/// Trains a model on `dataset` and writes `<out>.safetensors` and `<out>.json`.
pub fn train(
    dataset: &Dataset,
    dataset_hash: &str,
    settings: &TrainSettings,
    out: &Path,
    mut progress: impl FnMut(TrainProgress),
) -> Result<ModelManifest, ModelError> {
    let dim = dataset.header.settings.dim;
    let layout = Layout {
        dim,
        horizon: settings.horizon,
    };
    let schedule = CosineSchedule::new(settings.diffusion_steps);
    let mut rng = ChaCha8Rng::seed_from_u64(settings.seed);
    // Split episodes into training and validation.
    let n_val = ((dataset.episodes.len() as f64 * settings.validation_fraction).ceil() as usize)
        .clamp(1, dataset.episodes.len().saturating_sub(1).max(1));
    let (val_eps, train_eps) = dataset.episodes.split_at(n_val.min(dataset.episodes.len()));
    let normalizer = fit_normalizer(train_eps, layout, settings.cond_scale, &mut rng);
    let config = DenoiserConfig {
        dim,
        horizon: settings.horizon,
        width: settings.width,
        blocks: settings.blocks,
        embed: settings.embed,
    };
    let stem = out
        .file_name()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_else(|| "model".into());
    let mut manifest = ModelManifest {
        format: MANIFEST_FORMAT.into(),
        config,
        diffusion_steps: settings.diffusion_steps,
        schedule: "cosine".into(),
        prediction: "epsilon".into(),
        normalizer: normalizer.clone(),
        dataset_hash: dataset_hash.into(),
        dataset_episodes: dataset.episodes.len(),
        train: serde_json::to_value(settings).unwrap_or_default(),
        final_train_loss: f64::NAN,
        final_validation_loss: f64::NAN,
        parameters: 0,
        weights_file: format!("{stem}.safetensors"),
        weights_sha256: String::new(),
    };
    let (model, varmap) = DiffusionModel::init(manifest.clone(), settings.seed)?;
    manifest.parameters = DiffusionModel::parameters(&varmap);
    let train_sampler = Sampler {
        episodes: train_eps.iter().collect(),
        layout,
        norm: &normalizer,
        schedule: &schedule,
        embed: settings.embed,
    };
    let val_sampler = Sampler {
        episodes: val_eps.iter().collect(),
        ..train_sampler.clone_config()
    };
    // A fixed validation set.
    let mut val_rng = ChaCha8Rng::seed_from_u64(settings.seed ^ 0x5eed);
    let val_batches: Vec<Batch> = (0..8)
        .map(|_| val_sampler.batch(&mut val_rng, 256))
        .collect::<candle_core::Result<_>>()?;
    let validate = |model: &DiffusionModel| -> candle_core::Result<f64> {
        let mut total = 0.0;
        for b in &val_batches {
            let pred = model.net.forward(&b.x, &b.t, &b.cond)?;
            total += masked_mse(&pred, b)?.to_scalar::<f32>()? as f64;
        }
        Ok(total / val_batches.len() as f64)
    };
    let mut opt = AdamW::new(
        varmap.all_vars(),
        ParamsAdamW {
            lr: settings.lr,
            weight_decay: settings.weight_decay,
            ..ParamsAdamW::default()
        },
    )?;
    let mut ema = f64::NAN;
    let mut last_val = f64::NAN;
    for step in 1..=settings.steps {
        opt.set_learning_rate(learning_rate(settings, step));
        let b = train_sampler.batch(&mut rng, settings.batch)?;
        let pred = model.net.forward(&b.x, &b.t, &b.cond)?;
        let loss = masked_mse(&pred, &b)?;
        opt.backward_step(&loss)?;
        let l = loss.to_scalar::<f32>()? as f64;
        ema = if ema.is_nan() { l } else { 0.98 * ema + 0.02 * l };
        let validation = if step % 500 == 0 || step == settings.steps {
            last_val = validate(&model)?;
            Some(last_val)
        } else {
            None
        };
        progress(TrainProgress {
            step,
            loss: ema,
            validation,
        });
    }
    manifest.final_train_loss = ema;
    manifest.final_validation_loss = last_val;
    write_model(&varmap, &mut manifest, out, &stem)?;
    Ok(manifest)
}

/// Normalisation statistics from random windows of the training episodes.
fn fit_normalizer(
    train_eps: &[crate::collect::Episode],
    layout: Layout,
    cond_scale: f64,
    rng: &mut ChaCha8Rng,
) -> Normalizer {
    let mut fit_samples = Vec::new();
    let d = layout.len();
    let mut cond = vec![0.0; layout.cond_len()];
    for _ in 0..20_000.min(50 * train_eps.len()) {
        let e = &train_eps[rng.random_range(0..train_eps.len())];
        let mut x = vec![0.0; d];
        episode_window(e, rng.random_range(0..e.steps()), layout, &mut x, &mut cond);
        fit_samples.push(x);
    }
    Normalizer::fit(&fit_samples, cond_scale)
}

/// The learning rate of `step`: a linear warm-up, then cosine decay.
fn learning_rate(settings: &TrainSettings, step: usize) -> f64 {
    if step <= settings.warmup {
        settings.lr * step as f64 / settings.warmup.max(1) as f64
    } else {
        let f = (step - settings.warmup) as f64 / (settings.steps - settings.warmup).max(1) as f64;
        settings.lr_min + 0.5 * (settings.lr - settings.lr_min) * (1.0 + (std::f64::consts::PI * f).cos())
    }
}

/// Writes the weights, their hash in `manifest`, and the manifest next to them.
fn write_model(
    varmap: &candle_nn::VarMap,
    manifest: &mut ModelManifest,
    out: &Path,
    stem: &str,
) -> Result<(), ModelError> {
    let weights = out.with_file_name(&manifest.weights_file);
    if let Some(dir) = weights.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| ModelError::Io {
            file: dir.display().to_string(),
            source,
        })?;
    }
    varmap.save(&weights)?;
    manifest.weights_sha256 = {
        use sha2::{Digest, Sha256};
        let bytes = std::fs::read(&weights).map_err(|source| ModelError::Io {
            file: weights.display().to_string(),
            source,
        })?;
        format!("{:x}", Sha256::digest(&bytes))
    };
    let json = serde_json::to_string_pretty(&manifest).map_err(|e| ModelError::Manifest {
        file: out.display().to_string(),
        message: e.to_string(),
    })?;
    let manifest_path = out.with_file_name(format!("{stem}.json"));
    std::fs::write(&manifest_path, json).map_err(|source| ModelError::Io {
        file: manifest_path.display().to_string(),
        source,
    })?;
    Ok(())
}
