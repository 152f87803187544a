//! The denoiser's forward pass for inference, without candle: the same
//! network and weights (read from the loaded variables), as plain f32 dot
//! products. At the batch sizes of planning (8 candidates) candle's
//! per-operation overhead dominates: measured here, one candle call takes
//! 1.05 ms at batch 8 and 71 µs at batch 1 (`cargo bench --bench diffusion`).
//! This path also computes the step and goal embeddings once per call. The
//! training keeps candle (it needs autograd); a test checks that both passes
//! agree.

use candle_nn::VarMap;

/// `y = W x + b`, `W` row-major `[out, in]` as candle's `Linear`.
#[derive(Clone, Debug)]
struct Dense {
    w: Vec<f32>,
    b: Vec<f32>,
    n_in: usize,
    n_out: usize,
}

/// Sixteen partial sums, so the compiler vectorises the loop (AVX2 when the
/// caller is compiled for it).
#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 16];
    let (ca, cb) = (a.chunks_exact(16), b.chunks_exact(16));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..16 {
            acc[k] += x[k] * y[k];
        }
    }
    let mut s: f32 = acc.iter().sum();
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

impl Dense {
    /// `rows` inputs of `n_in` in `x` to `rows` outputs of `n_out`: each
    /// weight row is used for every input while it is in cache.
    #[inline(always)]
    fn apply_rows(&self, x: &[f32], rows: usize, out: &mut Vec<f32>) {
        out.clear();
        out.resize(rows * self.n_out, 0.0);
        for j in 0..self.n_out {
            let wj = &self.w[j * self.n_in..(j + 1) * self.n_in];
            for r in 0..rows {
                out[r * self.n_out + j] = self.b[j] + dot(wj, &x[r * self.n_in..(r + 1) * self.n_in]);
            }
        }
    }

    #[inline(always)]
    fn apply(&self, x: &[f32], out: &mut Vec<f32>) {
        out.clear();
        out.extend(
            (0..self.n_out).map(|j| self.b[j] + dot(&self.w[j * self.n_in..(j + 1) * self.n_in], &x[..self.n_in])),
        );
    }
}

#[derive(Clone, Debug)]
struct Norm {
    g: Vec<f32>,
    b: Vec<f32>,
}

impl Norm {
    /// Every row of `x` (rows of `g.len()`).
    #[inline(always)]
    fn apply_rows(&self, x: &[f32], out: &mut Vec<f32>) {
        let n = self.g.len();
        out.clear();
        for row in x.chunks_exact(n) {
            let mean = row.iter().sum::<f32>() / n as f32;
            let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n as f32;
            let inv = 1.0 / (var + 1e-5).sqrt();
            out.extend(
                row.iter()
                    .zip(&self.g)
                    .zip(&self.b)
                    .map(|((v, g), b)| (v - mean) * inv * g + b),
            );
        }
    }
}

/// Mish, `x tanh(ln(1 + e^x))`, with one exponential:
/// `tanh(ln(1 + e^x)) = n / (n + 2)` where `n = e^x (e^x + 2)`.
#[inline(always)]
fn mish(v: &mut [f32]) {
    for x in v {
        if *x < 20.0 {
            let e = x.exp();
            let n = e * (e + 2.0);
            *x *= n / (n + 2.0);
        }
    }
}

#[derive(Clone, Debug)]
struct Block {
    norm1: Norm,
    fc1: Dense,
    emb: Dense,
    norm2: Norm,
    fc2: Dense,
}

/// The inference copy of a [`super::model::Denoiser`].
#[derive(Clone, Debug)]
pub struct FastDenoiser {
    t1: Dense,
    t2: Dense,
    c1: Dense,
    input: Dense,
    blocks: Vec<Block>,
    out_norm: Norm,
    out: Dense,
    skip: Dense,
    d: usize,
    c: usize,
}

fn var(varmap: &VarMap, name: &str) -> candle_core::Result<(Vec<f32>, Vec<usize>)> {
    let data = varmap.data().lock().unwrap_or_else(|p| p.into_inner());
    let v = data
        .get(name)
        .ok_or_else(|| candle_core::Error::Msg(format!("the model has no variable `{name}`")))?;
    let t = v.as_tensor();
    Ok((t.flatten_all()?.to_vec1::<f32>()?, t.dims().to_vec()))
}

fn dense(varmap: &VarMap, name: &str, bias: bool) -> candle_core::Result<Dense> {
    let (w, dims) = var(varmap, &format!("{name}.weight"))?;
    let (n_out, n_in) = (dims[0], dims[1]);
    let b = if bias {
        var(varmap, &format!("{name}.bias"))?.0
    } else {
        vec![0.0; n_out]
    };
    Ok(Dense { w, b, n_in, n_out })
}

fn norm(varmap: &VarMap, name: &str) -> candle_core::Result<Norm> {
    Ok(Norm {
        g: var(varmap, &format!("{name}.weight"))?.0,
        b: var(varmap, &format!("{name}.bias"))?.0,
    })
}

impl FastDenoiser {
    /// Copies the weights of a denoiser with `blocks` blocks out of `varmap`.
    pub fn from_varmap(varmap: &VarMap, blocks: usize, d: usize, c: usize) -> candle_core::Result<Self> {
        Ok(FastDenoiser {
            t1: dense(varmap, "time.fc1", true)?,
            t2: dense(varmap, "time.fc2", true)?,
            c1: dense(varmap, "cond.fc1", true)?,
            input: dense(varmap, "input", true)?,
            blocks: (0..blocks)
                .map(|b| {
                    let p = format!("block{b}");
                    Ok(Block {
                        norm1: norm(varmap, &format!("{p}.norm1"))?,
                        fc1: dense(varmap, &format!("{p}.fc1"), true)?,
                        emb: dense(varmap, &format!("{p}.emb"), true)?,
                        norm2: norm(varmap, &format!("{p}.norm2"))?,
                        fc2: dense(varmap, &format!("{p}.fc2"), true)?,
                    })
                })
                .collect::<candle_core::Result<_>>()?,
            out_norm: norm(varmap, "out_norm")?,
            out: dense(varmap, "out", true)?,
            skip: dense(varmap, "skip", false)?,
            d,
            c,
        })
    }

    /// The predicted noise of `batch` samples `x` (`[batch, d]`) at the step
    /// embedded as `t` (one row, shared), conditioned on `cond` (`[batch, c]`).
    pub fn forward(&self, x: &[f32], t: &[f32], cond: &[f32], batch: usize) -> Vec<f32> {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked just above.
            return unsafe { self.forward_avx2(x, t, cond, batch) };
        }
        self.forward_body(x, t, cond, batch)
    }

    /// The same pass compiled for AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn forward_avx2(&self, x: &[f32], t: &[f32], cond: &[f32], batch: usize) -> Vec<f32> {
        self.forward_body(x, t, cond, batch)
    }

    #[inline(always)]
    fn forward_body(&self, x: &[f32], t: &[f32], cond: &[f32], batch: usize) -> Vec<f32> {
        let (d, c) = (self.d, self.c);
        let mut te = Vec::new();
        let mut tmp = Vec::new();
        self.t1.apply(t, &mut tmp);
        mish(&mut tmp);
        self.t2.apply(&tmp, &mut te);
        // The goal embedding and each block's projection of it, once per
        // distinct condition (the usual batch has one goal).
        let e2 = te.len() + self.c1.n_out;
        let mut emb = Vec::with_capacity(batch * e2);
        let mut block_emb: Vec<Vec<f32>> = vec![Vec::with_capacity(batch * self.input.n_out); self.blocks.len()];
        let mut ce = Vec::new();
        let mut one = Vec::new();
        for r in 0..batch {
            let cr = &cond[r * c..(r + 1) * c];
            if r > 0 && cr == &cond[(r - 1) * c..r * c] {
                emb.extend_from_within((r - 1) * e2..r * e2);
                for be in &mut block_emb {
                    let w = be.len() / r;
                    be.extend_from_within((r - 1) * w..r * w);
                }
                continue;
            }
            self.c1.apply(cr, &mut ce);
            mish(&mut ce);
            let start = emb.len();
            emb.extend_from_slice(&te);
            emb.extend_from_slice(&ce);
            for (b, be) in self.blocks.iter().zip(&mut block_emb) {
                b.emb.apply(&emb[start..start + e2], &mut one);
                be.extend_from_slice(&one);
            }
        }
        let mut input = Vec::with_capacity(batch * self.input.n_in);
        for r in 0..batch {
            input.extend_from_slice(&x[r * d..(r + 1) * d]);
            input.extend_from_slice(&emb[r * e2..(r + 1) * e2]);
        }
        let (mut h, mut z, mut u, mut e) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        self.input.apply_rows(&input, batch, &mut h);
        for (b, be) in self.blocks.iter().zip(&block_emb) {
            b.norm1.apply_rows(&h, &mut u);
            mish(&mut u);
            b.fc1.apply_rows(&u, batch, &mut z);
            for (zi, ei) in z.iter_mut().zip(be) {
                *zi += ei;
            }
            b.norm2.apply_rows(&z, &mut u);
            mish(&mut u);
            b.fc2.apply_rows(&u, batch, &mut e);
            for (hi, ei) in h.iter_mut().zip(&e) {
                *hi += ei;
            }
        }
        self.out_norm.apply_rows(&h, &mut u);
        self.out.apply_rows(&u, batch, &mut z);
        self.skip.apply_rows(x, batch, &mut e);
        for (zi, ei) in z.iter_mut().zip(&e) {
            *zi += ei;
        }
        z
    }
}
