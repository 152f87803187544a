//! The denoiser `eps_theta(x_i, i, y)`: a residual MLP over the flattened
//! trajectory window, conditioned on the step and on the goal in the
//! canonical frame. Why an MLP and not Diffuser's temporal U-Net: measured
//! here, candle's CPU `conv1d` is ~40x slower than an MLP of similar size (a
//! 462k-parameter conv ResNet: 21.8 ms forward at batch 16; a 263k MLP:
//! 0.52 ms), so the U-Net cannot run K = 20 steps within a control period on
//! 2 cores. Weights are safetensors next to a JSON manifest that the loader
//! checks.

use super::frame::{Layout, Normalizer};
use candle_core::{DType, Device, Tensor};
use candle_nn::{Module, VarBuilder, VarMap};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Architecture of the denoiser.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DenoiserConfig {
    pub dim: usize,
    pub horizon: usize,
    pub width: usize,
    pub blocks: usize,
    /// Width of the sinusoidal step embedding and of the conditioning embedding.
    pub embed: usize,
}

impl DenoiserConfig {
    pub fn layout(&self) -> Layout {
        Layout {
            dim: self.dim,
            horizon: self.horizon,
        }
    }
}

struct Block {
    norm1: candle_nn::LayerNorm,
    fc1: candle_nn::Linear,
    emb: candle_nn::Linear,
    norm2: candle_nn::LayerNorm,
    fc2: candle_nn::Linear,
}

/// The network.
pub struct Denoiser {
    pub config: DenoiserConfig,
    t1: candle_nn::Linear,
    t2: candle_nn::Linear,
    c1: candle_nn::Linear,
    input: candle_nn::Linear,
    blocks: Vec<Block>,
    out_norm: candle_nn::LayerNorm,
    out: candle_nn::Linear,
    /// A linear path from the noisy input to the output: at high noise the
    /// noise is nearly the input itself, which the MLP alone learns poorly.
    skip: candle_nn::Linear,
}

/// Mish, `x tanh(softplus(x))` (candle's `ops::mish` adds an f64 scalar
/// tensor to f32 data and fails).
fn mish(x: &Tensor) -> candle_core::Result<Tensor> {
    x * (x.exp()? + 1.0)?.log()?.tanh()?
}

impl Denoiser {
    pub fn new(config: DenoiserConfig, vb: VarBuilder) -> candle_core::Result<Self> {
        let d = config.layout().len();
        let (w, e) = (config.width, config.embed);
        let ln = |n: usize, name: &str| candle_nn::layer_norm(n, 1e-5, vb.pp(name));
        let mut blocks = Vec::with_capacity(config.blocks);
        for b in 0..config.blocks {
            let p = format!("block{b}");
            blocks.push(Block {
                norm1: ln(w, &format!("{p}.norm1"))?,
                fc1: candle_nn::linear(w, w, vb.pp(format!("{p}.fc1")))?,
                emb: candle_nn::linear(2 * e, w, vb.pp(format!("{p}.emb")))?,
                norm2: ln(w, &format!("{p}.norm2"))?,
                fc2: candle_nn::linear(w, w, vb.pp(format!("{p}.fc2")))?,
            });
        }
        Ok(Denoiser {
            t1: candle_nn::linear(e, e, vb.pp("time.fc1"))?,
            t2: candle_nn::linear(e, e, vb.pp("time.fc2"))?,
            c1: candle_nn::linear(config.layout().cond_len(), e, vb.pp("cond.fc1"))?,
            input: candle_nn::linear(d + 2 * e, w, vb.pp("input"))?,
            blocks,
            out_norm: ln(w, "out_norm")?,
            out: candle_nn::linear(w, d, vb.pp("out"))?,
            skip: candle_nn::linear_no_bias(d, d, vb.pp("skip"))?,
            config,
        })
    }

    /// `x`: `[B, D]` noisy samples, `t`: `[B, embed]` step embeddings,
    /// `cond`: `[B, C]` scaled goals. Returns the predicted noise `[B, D]`.
    pub fn forward(&self, x: &Tensor, t: &Tensor, cond: &Tensor) -> candle_core::Result<Tensor> {
        let te = self.t2.forward(&mish(&self.t1.forward(t)?)?)?;
        let ce = mish(&self.c1.forward(cond)?)?;
        let emb = Tensor::cat(&[&te, &ce], 1)?;
        let mut h = self.input.forward(&Tensor::cat(&[x, &emb], 1)?)?;
        for b in &self.blocks {
            let z = b.fc1.forward(&mish(&b.norm1.forward(&h)?)?)?;
            let z = z.broadcast_add(&b.emb.forward(&emb)?)?;
            let z = b.fc2.forward(&mish(&b.norm2.forward(&z)?)?)?;
            h = (h + z)?;
        }
        self.out.forward(&self.out_norm.forward(&h)?)? + self.skip.forward(x)?
    }
}

/// Sinusoidal embedding of diffusion step `i` (as in Diffuser / DDPM).
pub fn step_embedding(i: usize, width: usize, out: &mut Vec<f32>) {
    let half = width / 2;
    for k in 0..half {
        let freq = (-(10_000f64.ln()) * k as f64 / half.max(1) as f64).exp();
        out.push((i as f64 * freq).sin() as f32);
    }
    for k in 0..half {
        let freq = (-(10_000f64.ln()) * k as f64 / half.max(1) as f64).exp();
        out.push((i as f64 * freq).cos() as f32);
    }
    for _ in 2 * half..width {
        out.push(0.0);
    }
}

/// Initialises every variable from a seeded generator (candle's CPU
/// generator cannot be seeded), so that training is reproducible.
pub fn seeded_init(varmap: &VarMap, seed: u64) -> candle_core::Result<()> {
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(seed);
    let data = varmap.data().lock().expect("varmap lock");
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in names {
        let var = &data[name];
        let shape = var.shape().clone();
        let n = shape.elem_count();
        let values: Vec<f32> = if name.ends_with(".weight") && shape.rank() == 2 {
            // Kaiming-uniform on the fan-in, as candle's default.
            let bound = (1.0 / shape.dims()[1] as f64).sqrt();
            (0..n).map(|_| rng.random_range(-bound..bound) as f32).collect()
        } else if name.contains("norm") && name.ends_with(".weight") {
            vec![1.0; n]
        } else {
            vec![0.0; n]
        };
        var.set(&Tensor::from_vec(values, shape, var.device())?)?;
    }
    Ok(())
}

/// What the model file's manifest records.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelManifest {
    pub format: String,
    pub config: DenoiserConfig,
    pub diffusion_steps: usize,
    pub schedule: String,
    pub prediction: String,
    pub normalizer: Normalizer,
    pub dataset_hash: String,
    pub dataset_episodes: usize,
    pub train: serde_json::Value,
    pub final_train_loss: f64,
    pub final_validation_loss: f64,
    pub parameters: usize,
    pub weights_file: String,
    pub weights_sha256: String,
}

pub const MANIFEST_FORMAT: &str = "petrel-denoiser-v1";

#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("{file}: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}: not a model manifest: {message}")]
    Manifest { file: String, message: String },
    #[error("{file}: manifest format `{found}`, this build reads `{MANIFEST_FORMAT}`")]
    Format { file: String, found: String },
    #[error("{file}: the weights do not match the manifest ({message})")]
    Mismatch { file: String, message: String },
    #[error("model: {0}")]
    Candle(#[from] candle_core::Error),
}

/// A loaded model: network, normalisation and device.
pub struct DiffusionModel {
    pub manifest: ModelManifest,
    pub net: Denoiser,
    pub device: Device,
    /// The inference copy of the loaded weights (none while training).
    fast: Option<super::fast::FastDenoiser>,
    _varmap: VarMap,
}

fn sha256_file(path: &Path) -> Result<String, ModelError> {
    use sha2::{Digest, Sha256};
    let bytes = std::fs::read(path).map_err(|source| ModelError::Io {
        file: path.display().to_string(),
        source,
    })?;
    Ok(format!("{:x}", Sha256::digest(&bytes)))
}

impl DiffusionModel {
    /// A freshly initialised model (for training).
    pub fn init(manifest: ModelManifest, seed: u64) -> Result<(Self, VarMap), ModelError> {
        let device = Device::Cpu;
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &device);
        let net = Denoiser::new(manifest.config.clone(), vb)?;
        seeded_init(&varmap, seed)?;
        Ok((
            DiffusionModel {
                manifest,
                net,
                device,
                fast: None,
                _varmap: varmap.clone(),
            },
            varmap,
        ))
    }

    /// Loads `manifest.json`-style file and the weights it names, checking
    /// the format, the weights' hash and every tensor's shape.
    pub fn load(manifest_path: &Path) -> Result<Self, ModelError> {
        let file = manifest_path.display().to_string();
        let text = std::fs::read_to_string(manifest_path).map_err(|source| ModelError::Io {
            file: file.clone(),
            source,
        })?;
        let manifest: ModelManifest = serde_json::from_str(&text).map_err(|e| ModelError::Manifest {
            file: file.clone(),
            message: e.to_string(),
        })?;
        if manifest.format != MANIFEST_FORMAT {
            return Err(ModelError::Format {
                file,
                found: manifest.format,
            });
        }
        let d = manifest.config.layout().len();
        if manifest.normalizer.mean.len() != d || manifest.normalizer.std.len() != d {
            return Err(ModelError::Mismatch {
                file,
                message: format!(
                    "normaliser has {} features, the network {d}",
                    manifest.normalizer.mean.len()
                ),
            });
        }
        let weights: PathBuf = manifest_path.with_file_name(&manifest.weights_file);
        let hash = sha256_file(&weights)?;
        if hash != manifest.weights_sha256 {
            return Err(ModelError::Mismatch {
                file,
                message: format!(
                    "{} has sha256 {hash}, the manifest says {}",
                    weights.display(),
                    manifest.weights_sha256
                ),
            });
        }
        let device = Device::Cpu;
        let mut varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &device);
        let net = Denoiser::new(manifest.config.clone(), vb)?;
        varmap.load(&weights).map_err(|e| ModelError::Mismatch {
            file: file.clone(),
            message: e.to_string(),
        })?;
        let layout = manifest.config.layout();
        let fast =
            super::fast::FastDenoiser::from_varmap(&varmap, manifest.config.blocks, layout.len(), layout.cond_len())?;
        Ok(DiffusionModel {
            manifest,
            net,
            device,
            fast: Some(fast),
            _varmap: varmap,
        })
    }

    pub fn layout(&self) -> Layout {
        self.manifest.config.layout()
    }

    /// Predicts the noise of a batch of normalised samples at step `i`
    /// (the candle-free inference pass of a loaded model).
    pub fn predict_eps(&self, x: &[f32], i: usize, cond: &[f32], batch: usize) -> candle_core::Result<Vec<f32>> {
        self.predict_eps_with(x, i, cond, batch, false)
    }

    /// [`Self::predict_eps`] by the inference pass compiled for any x86-64
    /// (no AVX2 or FMA), for the test that it agrees with the fast one.
    #[doc(hidden)]
    pub fn predict_eps_portable(
        &self,
        x: &[f32],
        i: usize,
        cond: &[f32],
        batch: usize,
    ) -> candle_core::Result<Vec<f32>> {
        self.predict_eps_with(x, i, cond, batch, true)
    }

    fn predict_eps_with(
        &self,
        x: &[f32],
        i: usize,
        cond: &[f32],
        batch: usize,
        portable: bool,
    ) -> candle_core::Result<Vec<f32>> {
        let (d, c) = (self.layout().len(), self.layout().cond_len());
        if x.len() != batch * d || cond.len() != batch * c {
            return Err(candle_core::Error::Msg(format!(
                "a batch of {batch} needs {} inputs and {} conditions, got {} and {}",
                batch * d,
                batch * c,
                x.len(),
                cond.len()
            )));
        }
        match &self.fast {
            Some(f) => {
                let mut t = Vec::with_capacity(self.manifest.config.embed);
                step_embedding(i, self.manifest.config.embed, &mut t);
                Ok(if portable {
                    f.forward_portable(x, &t, cond, batch)
                } else {
                    f.forward(x, &t, cond, batch)
                })
            }
            None => self.predict_eps_candle(x, i, cond, batch),
        }
    }

    /// [`Self::predict_eps`] through candle's network.
    pub fn predict_eps_candle(&self, x: &[f32], i: usize, cond: &[f32], batch: usize) -> candle_core::Result<Vec<f32>> {
        let d = self.layout().len();
        let c = self.layout().cond_len();
        let e = self.manifest.config.embed;
        let mut t = Vec::with_capacity(batch * e);
        let mut one = Vec::with_capacity(e);
        step_embedding(i, e, &mut one);
        for _ in 0..batch {
            t.extend_from_slice(&one);
        }
        let x = Tensor::from_slice(x, (batch, d), &self.device)?;
        let t = Tensor::from_vec(t, (batch, e), &self.device)?;
        let cond = Tensor::from_slice(cond, (batch, c), &self.device)?;
        self.net.forward(&x, &t, &cond)?.flatten_all()?.to_vec1::<f32>()
    }

    /// Number of parameters.
    pub fn parameters(varmap: &VarMap) -> usize {
        varmap.all_vars().iter().map(|v| v.elem_count()).sum()
    }
}
