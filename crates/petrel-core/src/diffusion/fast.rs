//! The denoiser's forward pass for inference, without candle: the same
//! network and weights (read from the loaded variables), as plain f32
//! products over packed weight tiles. At the batch sizes of planning (8
//! candidates) candle's per-operation overhead dominates: measured here, one candle call takes
//! 1.05 ms at batch 8 and 71 µs at batch 1 (`cargo bench --bench diffusion`).
//! This path also computes the step and goal embeddings once per call. The
//! training keeps candle (it needs autograd); a test checks that both passes
//! agree.

use candle_nn::VarMap;

/// Output lanes of a packed weight tile: eight, one AVX register.
const LANES: usize = 8;

/// One weight tile (`[n_in, LANES]`) against `R` input rows: `R x LANES`
/// sums, by plain multiply-adds (what any x86-64 runs).
#[inline(always)]
fn tile_plain<const R: usize>(wt: &[f32], xs: &[&[f32]; R]) -> [[f32; LANES]; R] {
    let mut acc = [[0.0f32; LANES]; R];
    for (i, w) in wt.chunks_exact(LANES).enumerate() {
        for r in 0..R {
            let xv = xs[r][i];
            for l in 0..LANES {
                acc[r][l] += xv * w[l];
            }
        }
    }
    acc
}

/// [`tile_plain`] in AVX2 registers with fused multiply-adds: the tile's
/// row of `LANES` weights loaded once per input, each input row's entry
/// broadcast against it, `R` accumulators held in registers (the compiler
/// did not vectorise the plain loop across the lanes: measured, it kept the
/// sums on the stack, 2.2x slower than the dot products it replaced).
///
/// # Safety
/// The CPU must have AVX2 and FMA; `wt` holds `xs[r].len() * LANES` weights.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn tile_fma<const R: usize>(wt: &[f32], xs: &[&[f32]; R], n_in: usize) -> [[f32; LANES]; R] {
    use std::arch::x86_64::*;
    debug_assert!(wt.len() == n_in * LANES && xs.iter().all(|x| x.len() == n_in));
    let mut acc = [_mm256_setzero_ps(); R];
    let w = wt.as_ptr();
    for i in 0..n_in {
        let wi = _mm256_loadu_ps(w.add(i * LANES));
        for r in 0..R {
            acc[r] = _mm256_fmadd_ps(_mm256_set1_ps(*xs[r].get_unchecked(i)), wi, acc[r]);
        }
    }
    let mut out = [[0.0f32; LANES]; R];
    for r in 0..R {
        _mm256_storeu_ps(out[r].as_mut_ptr(), acc[r]);
    }
    out
}

/// [`tile_fma`] for two neighbouring tiles (`wt0`, `wt1`) at once: `2 R`
/// accumulators, so that at the planner's batch share of 4 rows eight
/// independent fused multiply-adds are in flight (the two FMA ports' four
/// cycles of latency), each input entry broadcast once for both tiles. Each
/// sum adds the same products in the same order as [`tile_fma`].
///
/// # Safety
/// The CPU must have AVX2 and FMA; `wt0` and `wt1` hold `xs[r].len() * LANES`
/// weights each.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn tile_pair_fma<const R: usize>(
    wt0: &[f32],
    wt1: &[f32],
    xs: &[&[f32]; R],
    n_in: usize,
) -> ([[f32; LANES]; R], [[f32; LANES]; R]) {
    use std::arch::x86_64::*;
    debug_assert!(wt0.len() == n_in * LANES && wt1.len() == n_in * LANES && xs.iter().all(|x| x.len() == n_in));
    let mut acc0 = [_mm256_setzero_ps(); R];
    let mut acc1 = [_mm256_setzero_ps(); R];
    let (w0, w1) = (wt0.as_ptr(), wt1.as_ptr());
    for i in 0..n_in {
        let a = _mm256_loadu_ps(w0.add(i * LANES));
        let b = _mm256_loadu_ps(w1.add(i * LANES));
        for r in 0..R {
            let xv = _mm256_set1_ps(*xs[r].get_unchecked(i));
            acc0[r] = _mm256_fmadd_ps(xv, a, acc0[r]);
            acc1[r] = _mm256_fmadd_ps(xv, b, acc1[r]);
        }
    }
    let mut out0 = [[0.0f32; LANES]; R];
    let mut out1 = [[0.0f32; LANES]; R];
    for r in 0..R {
        _mm256_storeu_ps(out0[r].as_mut_ptr(), acc0[r]);
        _mm256_storeu_ps(out1[r].as_mut_ptr(), acc1[r]);
    }
    (out0, out1)
}

/// `y = W x + b`, `W` row-major `[out, in]` as candle's `Linear`, kept
/// packed for the batched product: tiles of [`LANES`] outputs, each
/// `[in, LANES]` (the last tile padded with zero rows).
#[derive(Clone, Debug)]
struct Dense {
    packed: Vec<f32>,
    b: Vec<f32>,
    n_in: usize,
    n_out: usize,
}

impl Dense {
    fn new(w: &[f32], b: Vec<f32>, n_in: usize, n_out: usize) -> Self {
        let tiles = n_out.div_ceil(LANES);
        let mut packed = vec![0.0f32; tiles * n_in * LANES];
        for j in 0..n_out {
            let (t, l) = (j / LANES, j % LANES);
            for i in 0..n_in {
                packed[(t * n_in + i) * LANES + l] = w[j * n_in + i];
            }
        }
        Dense { packed, b, n_in, n_out }
    }

    /// `rows` inputs of `n_in` in `x` to `rows` outputs of `n_out`, `R`
    /// rows at a time against one tile of outputs: `R x LANES` sums held in
    /// registers while the tile's weights stream past once.
    #[inline(always)]
    fn apply_rows<const FMA: bool>(&self, x: &[f32], rows: usize, out: &mut Vec<f32>) {
        out.clear();
        out.resize(rows * self.n_out, 0.0);
        let mut r0 = 0;
        while rows - r0 >= 8 {
            self.tile::<8, FMA>(x, r0, out);
            r0 += 8;
        }
        while rows - r0 >= 4 {
            self.tile::<4, FMA>(x, r0, out);
            r0 += 4;
        }
        while r0 < rows {
            self.tile::<1, FMA>(x, r0, out);
            r0 += 1;
        }
    }

    #[inline(always)]
    fn tile<const R: usize, const FMA: bool>(&self, x: &[f32], r0: usize, out: &mut [f32]) {
        let n_in = self.n_in;
        let xs: [&[f32]; R] = std::array::from_fn(|r| &x[(r0 + r) * n_in..(r0 + r + 1) * n_in]);
        let tile = |t: usize| &self.packed[t * n_in * LANES..(t + 1) * n_in * LANES];
        let tiles = self.packed.len() / (n_in * LANES);
        let mut t = 0;
        // Two tiles at a time where their 2 R accumulators fit the sixteen
        // AVX registers beside the two weight rows and the broadcast.
        #[cfg(target_arch = "x86_64")]
        if FMA && R <= 6 {
            while t + 1 < tiles {
                // SAFETY: FMA is true only on the path `forward` takes after
                // detecting AVX2 and FMA; each tile holds `n_in * LANES`.
                let (a0, a1) = unsafe { tile_pair_fma::<R>(tile(t), tile(t + 1), &xs, n_in) };
                self.store::<R>(&a0, t, r0, out);
                self.store::<R>(&a1, t + 1, r0, out);
                t += 2;
            }
        }
        for t in t..tiles {
            let wt = tile(t);
            let acc = if FMA {
                #[cfg(target_arch = "x86_64")]
                {
                    // SAFETY: FMA is true only on the path `forward` takes
                    // after detecting AVX2 and FMA.
                    unsafe { tile_fma::<R>(wt, &xs, n_in) }
                }
                #[cfg(not(target_arch = "x86_64"))]
                tile_plain::<R>(wt, &xs)
            } else {
                tile_plain::<R>(wt, &xs)
            };
            self.store::<R>(&acc, t, r0, out);
        }
    }

    /// Tile `t`'s sums of rows `r0..r0 + R`, plus the bias, into `out`.
    #[inline(always)]
    fn store<const R: usize>(&self, acc: &[[f32; LANES]; R], t: usize, r0: usize, out: &mut [f32]) {
        let n_out = self.n_out;
        let j0 = t * LANES;
        let width = LANES.min(n_out - j0);
        for (r, a) in acc.iter().enumerate() {
            let o = &mut out[(r0 + r) * n_out + j0..(r0 + r) * n_out + j0 + width];
            for l in 0..width {
                o[l] = a[l] + self.b[j0 + l];
            }
        }
    }

    /// One input (the first `n_in` of `x`): [`Dense::apply_rows`] of one row.
    #[inline(always)]
    fn apply<const FMA: bool>(&self, x: &[f32], out: &mut Vec<f32>) {
        self.apply_rows::<FMA>(&x[..self.n_in], 1, out);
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

/// `e^x` for `x <= 88` in f32 arithmetic only, so that a loop of it
/// vectorises: `2^n e^f` with `n` the nearest integer to `x log2 e`,
/// `f = x - n ln 2` and `e^f`, `|f| <= ln2 / 2`, by its degree-6 Taylor
/// polynomial (relative error below 5e-7 against `f32::exp`, checked in the
/// tests); clamped to `[-87, 88]`.
#[inline(always)]
fn exp_f32(x: f32) -> f32 {
    let x = x.clamp(-87.0, 88.0);
    let y = x * std::f32::consts::LOG2_E;
    // Round to nearest by the 1.5 * 2^23 trick: arithmetic only.
    let n = (y + 12_582_912.0) - 12_582_912.0;
    // f = x - n ln 2 in two parts (Cody and Waite): the high part of ln 2
    // has few bits, so n * LN2_HI is exact.
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    let f = (x - n * LN2_HI) - n * LN2_LO;
    // e^f on |f| <= ln2 / 2.
    let p = 1.0 + f * (1.0 + f * (0.5 + f * (1.0 / 6.0 + f * (1.0 / 24.0 + f * (1.0 / 120.0 + f * (1.0 / 720.0))))));
    let scale = f32::from_bits(((n as i32 + 127) as u32) << 23);
    p * scale
}

/// Mish, `x tanh(ln(1 + e^x))`, with one exponential:
/// `tanh(ln(1 + e^x)) = n / (n + 2)` where `n = e^x (e^x + 2)`; `x` itself
/// from 20 on (where the factor is 1 in f32). Branch-free, so it vectorises.
#[inline(always)]
fn mish(v: &mut [f32]) {
    for x in v {
        let e = exp_f32(x.min(20.0));
        let n = e * (e + 2.0);
        let m = *x * (n / (n + 2.0));
        *x = if *x < 20.0 { m } else { *x };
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
    Ok(Dense::new(&w, b, n_in, n_out))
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
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has AVX2 and FMA, checked just above.
            return unsafe { self.forward_avx2(x, t, cond, batch) };
        }
        self.forward_portable(x, t, cond, batch)
    }

    /// The same pass for any x86-64 (no AVX2, no fused multiply-adds).
    pub fn forward_portable(&self, x: &[f32], t: &[f32], cond: &[f32], batch: usize) -> Vec<f32> {
        self.forward_body::<false>(x, t, cond, batch)
    }

    /// The same pass compiled for AVX2 with fused multiply-adds.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn forward_avx2(&self, x: &[f32], t: &[f32], cond: &[f32], batch: usize) -> Vec<f32> {
        self.forward_body::<true>(x, t, cond, batch)
    }

    #[inline(always)]
    fn forward_body<const FMA: bool>(&self, x: &[f32], t: &[f32], cond: &[f32], batch: usize) -> Vec<f32> {
        let (d, c) = (self.d, self.c);
        let mut te = Vec::new();
        let mut tmp = Vec::new();
        self.t1.apply::<FMA>(t, &mut tmp);
        mish(&mut tmp);
        self.t2.apply::<FMA>(&tmp, &mut te);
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
            self.c1.apply::<FMA>(cr, &mut ce);
            mish(&mut ce);
            let start = emb.len();
            emb.extend_from_slice(&te);
            emb.extend_from_slice(&ce);
            for (b, be) in self.blocks.iter().zip(&mut block_emb) {
                b.emb.apply::<FMA>(&emb[start..start + e2], &mut one);
                be.extend_from_slice(&one);
            }
        }
        let mut input = Vec::with_capacity(batch * self.input.n_in);
        for r in 0..batch {
            input.extend_from_slice(&x[r * d..(r + 1) * d]);
            input.extend_from_slice(&emb[r * e2..(r + 1) * e2]);
        }
        let (mut h, mut z, mut u, mut e) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        self.input.apply_rows::<FMA>(&input, batch, &mut h);
        for (b, be) in self.blocks.iter().zip(&block_emb) {
            b.norm1.apply_rows(&h, &mut u);
            mish(&mut u);
            b.fc1.apply_rows::<FMA>(&u, batch, &mut z);
            for (zi, ei) in z.iter_mut().zip(be) {
                *zi += ei;
            }
            b.norm2.apply_rows(&z, &mut u);
            mish(&mut u);
            b.fc2.apply_rows::<FMA>(&u, batch, &mut e);
            for (hi, ei) in h.iter_mut().zip(&e) {
                *hi += ei;
            }
        }
        self.out_norm.apply_rows(&h, &mut u);
        self.out.apply_rows::<FMA>(&u, batch, &mut z);
        self.skip.apply_rows::<FMA>(x, batch, &mut e);
        for (zi, ei) in z.iter_mut().zip(&e) {
            *zi += ei;
        }
        z
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_arithmetic_exponential_is_f32_exact_to_a_few_ulps() {
        let mut worst = 0.0f32;
        let mut x = -87.0f32;
        while x <= 20.0 {
            let (a, b) = (exp_f32(x), x.exp());
            worst = worst.max(((a - b) / b).abs());
            x += 0.00173;
        }
        assert!(worst < 5e-7, "relative error {worst}");
        // Clamped below: tiny, not a wrapped exponent.
        assert!((0.0..1e-37).contains(&exp_f32(-200.0)), "{}", exp_f32(-200.0));
        let mut v = vec![-30.0f32, -1.0, 0.0, 1.0, 19.9, 20.0, 50.0];
        mish(&mut v);
        let want = |x: f32| x * ((1.0 + x.exp()).ln()).tanh();
        for (m, x) in v.iter().zip([-30.0f32, -1.0, 0.0, 1.0, 19.9, 20.0, 50.0]) {
            let w = if x >= 20.0 { x } else { want(x) };
            assert!((m - w).abs() <= 1e-6 * (1.0 + w.abs()), "mish({x}) = {m}, want {w}");
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn two_tiles_at_once_sum_as_one_tile_at_a_time_to_the_bit() {
        if !(std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")) {
            return;
        }
        let n_in = 37;
        let w: Vec<f32> = (0..2 * n_in * LANES)
            .map(|i| ((i * 7919) % 997) as f32 / 311.0 - 1.6)
            .collect();
        let rows: Vec<Vec<f32>> = (0..4)
            .map(|r| (0..n_in).map(|i| ((r * 31 + i) as f32 * 0.71).sin()).collect())
            .collect();
        let xs: [&[f32]; 4] = std::array::from_fn(|r| rows[r].as_slice());
        let (w0, w1) = w.split_at(n_in * LANES);
        // SAFETY: AVX2 and FMA detected above; each tile holds n_in * LANES.
        let (pair, one, two) = unsafe {
            (
                tile_pair_fma::<4>(w0, w1, &xs, n_in),
                tile_fma::<4>(w0, &xs, n_in),
                tile_fma::<4>(w1, &xs, n_in),
            )
        };
        assert_eq!(pair, (one, two));
    }

    #[test]
    fn the_tiled_product_is_the_plain_one_for_any_rows_and_widths() {
        for (n_in, n_out) in [(3, 5), (17, 8), (64, 192), (40, 13)] {
            let w: Vec<f32> = (0..n_in * n_out)
                .map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0)
                .collect();
            let b: Vec<f32> = (0..n_out).map(|j| j as f32 * 0.1).collect();
            let dense = Dense::new(&w, b.clone(), n_in, n_out);
            for rows in [1, 3, 4, 8, 13] {
                let x: Vec<f32> = (0..rows * n_in).map(|i| (i as f32 * 0.37).sin()).collect();
                let (mut fused, mut plain) = (Vec::new(), Vec::new());
                dense.apply_rows::<true>(&x, rows, &mut fused);
                dense.apply_rows::<false>(&x, rows, &mut plain);
                for r in 0..rows {
                    for j in 0..n_out {
                        let want: f32 = b[j] + (0..n_in).map(|i| w[j * n_in + i] * x[r * n_in + i]).sum::<f32>();
                        for got in [fused[r * n_out + j], plain[r * n_out + j]] {
                            assert!((got - want).abs() < 1e-4, "{n_in}x{n_out} rows {rows}: {got} vs {want}");
                        }
                    }
                }
            }
        }
    }
}
