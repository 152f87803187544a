//! A structured dense QP solver for the projection with dynamics: the
//! positions are eliminated (`p_k = p_0 + dt sum_{i<k} u_i`, exact), leaving
//! `min 1/2 u'Gu + a'u` over the controls with `G = blockdiag(wp dt^2 L'L + wu I)`
//! the same `H x H` block for every axis, so `G^-1` is computed once per
//! (H, dt, weights) and reused by every projection. Constraints are the
//! control box and position half-spaces `n' p_k >= b` (workspace box and the
//! linearised obstacles). It is solved by the dual active-set method of
//! Goldfarb & Idnani (1983), which starts at the unconstrained minimum and
//! adds violated constraints one by one: fast when few are active, as for a
//! warm, nearly feasible denoiser sample.

/// One inequality row.
#[derive(Clone, Debug, PartialEq)]
pub enum GiRow {
    /// `sign * u[index] >= b`.
    Control { index: usize, sign: f64 },
    /// `normal' p_k >= b` (k >= 1), in terms of the positions; the entries
    /// past `dim` are 0.
    Position { step: usize, normal: [f64; 3] },
}

/// `G^-1` of one axis block and the prefix sums of its columns.
#[derive(Clone, Debug)]
pub struct Factor {
    pub horizon: usize,
    pub dt: f64,
    pub wp: f64,
    pub wu: f64,
    /// `H x H`, row-major (symmetric).
    ginv: Vec<f64>,
    /// `prefix[k] = sum_{i<k} ginv[:, i]`, `(H+1) x H`.
    prefix: Vec<f64>,
    /// `dprefix[k][l] = sum_{r<l} prefix[k][r]`, `(H+1) x (H+1)`: the inner
    /// products of two position rows' `G^-1` images in O(dim).
    dprefix: Vec<f64>,
}

impl Factor {
    pub fn new(horizon: usize, dt: f64, wp: f64, wu: f64) -> Self {
        let h = horizon;
        // (L'L)_{ij} = number of k in 1..=H with i < k and j < k = H - max(i, j).
        let mut g = vec![0.0; h * h];
        for i in 0..h {
            for j in 0..h {
                g[i * h + j] = wp * dt * dt * (h - i.max(j)) as f64 + if i == j { wu } else { 0.0 };
            }
        }
        let ginv = invert_spd(&g, h);
        let mut prefix = vec![0.0; (h + 1) * h];
        for k in 1..=h {
            for r in 0..h {
                prefix[k * h + r] = prefix[(k - 1) * h + r] + ginv[r * h + (k - 1)];
            }
        }
        let mut dprefix = vec![0.0; (h + 1) * (h + 1)];
        for k in 0..=h {
            for l in 1..=h {
                dprefix[k * (h + 1) + l] = dprefix[k * (h + 1) + l - 1] + prefix[k * h + (l - 1)];
            }
        }
        Factor {
            horizon,
            dt,
            wp,
            wu,
            ginv,
            prefix,
            dprefix,
        }
    }

    pub fn matches(&self, horizon: usize, dt: f64, wp: f64, wu: f64) -> bool {
        self.horizon == horizon && self.dt == dt && self.wp == wp && self.wu == wu
    }
}

/// Inverse of a symmetric positive definite matrix by Cholesky.
fn invert_spd(a: &[f64], n: usize) -> Vec<f64> {
    let l = cholesky(a, n).expect("G is positive definite (wu > 0)");
    let mut inv = vec![0.0; n * n];
    let mut e = vec![0.0; n];
    for c in 0..n {
        e.iter_mut().for_each(|x| *x = 0.0);
        e[c] = 1.0;
        chol_solve(&l, n, &mut e);
        for r in 0..n {
            inv[r * n + c] = e[r];
        }
    }
    inv
}

/// Lower Cholesky factor, or None when not positive definite.
fn cholesky(a: &[f64], n: usize) -> Option<Vec<f64>> {
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k];
            }
            if i == j {
                if s <= 1e-14 {
                    return None;
                }
                l[i * n + i] = s.sqrt();
            } else {
                l[i * n + j] = s / l[j * n + j];
            }
        }
    }
    Some(l)
}

fn chol_solve(l: &[f64], n: usize, b: &mut [f64]) {
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i * n + k] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= l[k * n + i] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
}

/// How a QP ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GiStatus {
    Solved,
    Infeasible,
    IterationLimit,
}

pub struct GiResult {
    pub u: Vec<f64>,
    pub status: GiStatus,
    pub iterations: u32,
}

/// The QP in the controls: `factor` for `G`, linear term `a` (`H * dim`),
/// rows with right-hand sides `b` (position rows already relative to `p_0`),
/// the rows from `relax` on (if any) relaxed.
pub struct GiProblem<'a> {
    pub factor: &'a Factor,
    pub dim: usize,
    pub a: &'a [f64],
    pub rows: &'a [GiRow],
    pub b: &'a [f64],
    pub relax: Option<Relax>,
}

/// Rows relaxed by slacks with an L1 penalty: row `j >= from` reads
/// `n_j' u + s_j >= b_j`, `s_j >= 0`, and the objective gains
/// `penalty * s_j`, the least-violation QP (Clarabel's, exactly), which
/// always has a solution when the other rows do. Eliminating the slacks
/// bounds the row's multiplier: `0 <= lambda_j <= penalty`, and a row at the
/// cap (`capped`) pushes with `penalty` whatever its violation. The dual
/// method keeps every relaxed multiplier in that box: an active relaxed
/// row that reaches the cap leaves the active set with its push kept in
/// `u`, as a row reaching zero leaves without one; a capped row that `u`
/// has moved past (`n' u > b`: its slack would be negative) is taken back,
/// as the row `-n' u >= -b` whose multiplier `mu = penalty - lambda` grows
/// from zero, in `[0, penalty]` too.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Relax {
    pub from: usize,
    pub penalty: f64,
}

impl GiProblem<'_> {
    fn n(&self) -> usize {
        self.factor.horizon * self.dim
    }

    /// The cap of row `j`'s multiplier: the penalty for a relaxed row,
    /// none for a hard one.
    #[inline(always)]
    fn cap(&self, j: usize) -> Option<f64> {
        match self.relax {
            Some(r) if j >= r.from => Some(r.penalty),
            _ => None,
        }
    }

    /// `M`'s diagonal entry at row `j`: `n_j' G^-1 n_j`.
    #[inline(always)]
    fn m_diag(&self, j: usize) -> f64 {
        self.m_entry(&self.rows[j], &self.rows[j])
    }

    /// `G^-1 v` for a full vector, axis by axis as a sum of the columns of
    /// `G^-1` (its rows: it is symmetric) into `col`: contiguous
    /// multiply-adds four wide, where a dot product per entry was one chain
    /// of dependent additions over a strided `v` (measured, ~15 % of the
    /// solver's time).
    #[inline(always)]
    fn ginv_mul(&self, v: &[f64], col: &mut Vec<f64>, out: &mut [f64]) {
        let (h, d) = (self.factor.horizon, self.dim);
        for ax in 0..d {
            col.clear();
            col.resize(h, 0.0);
            for (c, g) in self.factor.ginv.chunks_exact(h).enumerate() {
                let vc = v[c * d + ax];
                for (o, gi) in col.iter_mut().zip(g) {
                    *o += vc * gi;
                }
            }
            for (r, x) in col.iter().enumerate() {
                out[r * d + ax] = *x;
            }
        }
    }

    /// `G^-1 n_row`.
    #[inline(always)]
    fn ginv_row(&self, row: &GiRow, out: &mut [f64]) {
        let (h, d, dt) = (self.factor.horizon, self.dim, self.factor.dt);
        out.iter_mut().for_each(|x| *x = 0.0);
        match row {
            GiRow::Control { index, sign } => {
                let (i, ax) = (index / d, index % d);
                for r in 0..h {
                    out[r * d + ax] = sign * self.factor.ginv[r * h + i];
                }
            }
            GiRow::Position { step, normal } => {
                for ax in 0..d {
                    let w = dt * normal[ax];
                    if w != 0.0 {
                        for r in 0..h {
                            out[r * d + ax] = w * self.factor.prefix[step * h + r];
                        }
                    }
                }
            }
        }
    }

    /// `n_a' G^-1 n_b` from the factor's tables, in O(dim).
    #[inline(always)]
    fn m_entry(&self, a: &GiRow, b: &GiRow) -> f64 {
        let (h, d, dt) = (self.factor.horizon, self.dim, self.factor.dt);
        match (a, b) {
            (GiRow::Control { index: i, sign: s }, GiRow::Control { index: j, sign: t }) => {
                if i % d == j % d {
                    s * t * self.factor.ginv[(i / d) * h + j / d]
                } else {
                    0.0
                }
            }
            (GiRow::Control { index, sign }, GiRow::Position { step, normal })
            | (GiRow::Position { step, normal }, GiRow::Control { index, sign }) => {
                sign * dt * normal[index % d] * self.factor.prefix[step * h + index / d]
            }
            (GiRow::Position { step: k, normal: n }, GiRow::Position { step: l, normal: m }) => {
                let nm: f64 = n.iter().zip(m.iter()).map(|(x, y)| x * y).sum();
                dt * dt * nm * self.factor.dprefix[k * (h + 1) + l]
            }
        }
    }

    /// `n_row' v`.
    #[inline(always)]
    fn dot_row(&self, row: &GiRow, v: &[f64]) -> f64 {
        let d = self.dim;
        match row {
            GiRow::Control { index, sign } => sign * v[*index],
            GiRow::Position { step, normal } => {
                let mut s = 0.0;
                for i in 0..*step {
                    for ax in 0..d {
                        s += normal[ax] * v[i * d + ax];
                    }
                }
                self.factor.dt * s
            }
        }
    }

    /// `cum[k] = sum_{i<k} u_i`, `(H+1) x dim`.
    #[inline(always)]
    fn prefix_sums(&self, u: &[f64], cum: &mut Vec<f64>) {
        let (h, d) = (self.factor.horizon, self.dim);
        cum.clear();
        cum.resize((h + 1) * d, 0.0);
        for i in 0..h {
            for ax in 0..d {
                cum[(i + 1) * d + ax] = cum[i * d + ax] + u[i * d + ax];
            }
        }
    }

    /// Row `j`'s slack `n' u - b`, its position rows from the prefix sums
    /// `u_cum` of `u`.
    #[inline(always)]
    fn slack(&self, j: usize, u: &[f64], u_cum: &[f64]) -> f64 {
        let (d, dt) = (self.dim, self.factor.dt);
        let v = match &self.rows[j] {
            GiRow::Control { index, sign } => sign * u[*index],
            GiRow::Position { step, normal } => dt * (0..d).map(|ax| normal[ax] * u_cum[step * d + ax]).sum::<f64>(),
        };
        v - self.b[j]
    }

    /// Every row's slack `n' u - b`, using prefix sums of `u` (in `cum`).
    #[inline(always)]
    fn slacks(&self, u: &[f64], cum: &mut Vec<f64>, out: &mut Vec<f64>) {
        self.prefix_sums(u, cum);
        out.clear();
        out.extend((0..self.rows.len()).map(|j| self.slack(j, u, cum)));
    }

    /// The rows whose slack at `u` is within `band` of zero, into `out`: at
    /// a linearisation point that solved the previous QP, its active rows,
    /// a hint for [`GiProblem::solve_in`], which starts with them held
    /// with equality. Rows violated at `u` (a cold start's rollout cutting
    /// through obstacles) are left out: they are no sign of the active set,
    /// and the solver's first full scan finds them.
    pub fn tight_rows(&self, ws: &mut GiWorkspace, u: &[f64], band: f64, out: &mut Vec<usize>) {
        self.slacks(u, &mut ws.cum, &mut ws.slacks);
        out.clear();
        out.extend(
            ws.slacks
                .iter()
                .enumerate()
                .filter(|(_, s)| s.abs() <= band)
                .map(|(j, _)| j),
        );
    }

    /// Goldfarb-Idnani dual active-set iterations.
    pub fn solve(&self, max_iterations: u32) -> GiResult {
        self.solve_in(&mut GiWorkspace::default(), &[], max_iterations)
    }

    /// The same iterations in `ws`'s buffers (no allocation once they have
    /// grown to the problem's size, but for the returned `u`), started from
    /// the rows of `hint` held with equality (see `warm_start`) and taking
    /// its violated rows first. Any violated row may join the active set
    /// next (the method ends at the one minimum whatever the order, the QP
    /// being strictly convex): rows likely to be active, such as those tight
    /// at the linearisation point, are found by scanning only them, and the
    /// full scan over every row is paid once they all hold.
    pub fn solve_in(&self, ws: &mut GiWorkspace, hint: &[usize], max_iterations: u32) -> GiResult {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has AVX2 and FMA, checked just above.
            return unsafe { self.solve_in_avx2(ws, hint, max_iterations) };
        }
        self.solve_in_portable(ws, hint, max_iterations)
    }

    /// The same iterations compiled for AVX2: the element-wise loops (the
    /// `z` update, the back substitution, `G^-1` products) four wide. No
    /// floating-point operation is reordered or fused (Rust contracts
    /// nothing unasked), so the result is the portable one bit for bit
    /// (tested).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn solve_in_avx2(&self, ws: &mut GiWorkspace, hint: &[usize], max_iterations: u32) -> GiResult {
        self.solve_either(ws, hint, max_iterations)
    }

    /// The same iterations for any CPU.
    #[doc(hidden)]
    pub fn solve_in_portable(&self, ws: &mut GiWorkspace, hint: &[usize], max_iterations: u32) -> GiResult {
        self.solve_either(ws, hint, max_iterations)
    }

    /// The iterations with the relaxed rows' bookkeeping compiled in only
    /// where there are relaxed rows (the hard QPs, most of them, pay
    /// nothing for it).
    #[inline(always)]
    fn solve_either(&self, ws: &mut GiWorkspace, hint: &[usize], max_iterations: u32) -> GiResult {
        if self.relax.is_some() {
            self.solve_body::<true>(ws, hint, max_iterations)
        } else {
            self.solve_body::<false>(ws, hint, max_iterations)
        }
    }

    #[inline(always)]
    fn solve_body<const RELAXED: bool>(&self, ws: &mut GiWorkspace, hint: &[usize], max_iterations: u32) -> GiResult {
        let n = self.n();
        ws.reset(n, self.rows.len());
        let mut u = vec![0.0; n];
        ws.neg_a.extend(self.a.iter().map(|x| -x));
        self.ginv_mul(&ws.neg_a, &mut ws.col, &mut u);
        if !hint.is_empty() {
            // `u0`'s prefix sums, read by the filter and the warm start.
            self.prefix_sums(&u, &mut ws.cum);
            if RELAXED {
                self.warm_start(ws, hint, &mut u);
            } else {
                // Of a hard QP's hint, only the rows that the unconstrained
                // minimum violates start held: the others are satisfied
                // without a push, and the warm start dropped nearly all of
                // them again for their negative multipliers, each paying its
                // join to the factor and its removal (measured on `static`,
                // `dsafempc`: of 9.0 hinted rows a projection, 3.9 stayed;
                // 3.8 stay of the 3.9 the filter keeps, at the same
                // iteration count). A row left out is still scanned first
                // ([`GiWorkspace::focus`]).
                let mut start = std::mem::take(&mut ws.start);
                start.clear();
                start.extend(hint.iter().copied().filter(|&j| self.slack(j, &u, &ws.cum) < 0.0));
                self.warm_start(ws, &start, &mut u);
                ws.start = start;
            }
        }
        let mut iterations = 0u32;
        // The rows scanned before the full scan: the hint, then the rows the
        // last full scan found violated (adding one moves `u`, but most of
        // the others stay violated: each full scan over every row, the
        // solver's main cost at a few active rows, then serves several
        // additions, and one more full scan proves that every row holds).
        ws.focus.clear();
        ws.focus.extend_from_slice(hint);
        loop {
            let mut next = None;
            if !ws.focus.is_empty() {
                self.prefix_sums(&u, &mut ws.cum);
                next = self.most_violated_of(&ws.focus, &u, &ws.cum, &ws.is_active, &ws.capped);
            }
            if next.is_none() {
                self.slacks(&u, &mut ws.cum, &mut ws.slacks);
                if RELAXED {
                    // A capped row is violated once `u` has moved past it.
                    for (s, c) in ws.slacks.iter_mut().zip(&ws.capped) {
                        if *c {
                            *s = -*s;
                        }
                    }
                }
                next = self.violated(&ws.slacks, &ws.is_active, &mut ws.focus);
            }
            let Some(p) = next else {
                return self.solved(u, &ws.active, iterations);
            };
            let row = &self.rows[p];
            // The row joins as `n_p' u >= b_p`, or, a capped row taken back,
            // as `-n_p' u >= -b_p`.
            let sign_p = if RELAXED && ws.capped[p] { -1.0 } else { 1.0 };
            self.ginv_row(row, &mut ws.hn);
            if RELAXED && sign_p < 0.0 {
                ws.hn.iter_mut().for_each(|x| *x = -*x);
            }
            let diag = self.m_diag(p);
            let cap_p = if RELAXED { self.cap(p) } else { None };
            let mut up = 0.0;
            loop {
                iterations += 1;
                if iterations > max_iterations {
                    return GiResult::new(u, GiStatus::IterationLimit, iterations);
                }
                // r = M^-1 N' G^-1 n_p ; z = G^-1 n_p - (G^-1 N) r
                ws.rhs.clear();
                if RELAXED {
                    ws.rhs.extend(
                        ws.active
                            .iter()
                            .zip(&ws.sign)
                            .map(|(&j, &sj)| sj * sign_p * self.m_entry(&self.rows[j], row)),
                    );
                } else {
                    ws.rhs
                        .extend(ws.active.iter().map(|&j| self.m_entry(&self.rows[j], row)));
                }
                ws.r.clone_from(&ws.rhs);
                ws.chol.forward(&mut ws.r);
                ws.y.clone_from(&ws.r);
                ws.chol.backward(&mut ws.r);
                ws.z.copy_from_slice(&ws.hn);
                for (rk, gk) in ws.r.iter().zip(ws.gn.chunks_exact(n)) {
                    for (zi, gi) in ws.z.iter_mut().zip(gk) {
                        *zi -= rk * gi;
                    }
                }
                let (t1, drop, to_cap) = if RELAXED {
                    self.bounded_dual_step(&ws.mult, &ws.r, &ws.active)
                } else {
                    let (t1, drop) = dual_step(&ws.mult, &ws.r);
                    (t1, drop, false)
                };
                // n_p' z = n_p' G^-1 n_p - (N' G^-1 n_p)' r.
                let zn = diag - ws.rhs.iter().zip(&ws.r).map(|(a, b)| a * b).sum::<f64>();
                let sp = sign_p * (self.dot_row(row, &u) - self.b[p]);
                let t2 = if zn > 1e-12 { -sp / zn } else { f64::INFINITY };
                // A relaxed row's own multiplier stops at its cap.
                let t3 = cap_p.map_or(f64::INFINITY, |c| (c - up).max(0.0));
                let t = t1.min(t2).min(t3);
                if !t.is_finite() {
                    return GiResult::new(u, GiStatus::Infeasible, iterations);
                }
                for (m, rk) in ws.mult.iter_mut().zip(&ws.r) {
                    *m -= t * rk;
                }
                up += t;
                if t2.is_finite() {
                    for (ui, zi) in u.iter_mut().zip(&ws.z) {
                        *ui += t * zi;
                    }
                }
                if t2 <= t1 && t2 <= t3 {
                    // Full step: p joins the active set.
                    if !ws.chol.push_forwarded(&ws.y, diag) {
                        return GiResult::new(u, GiStatus::IterationLimit, iterations);
                    }
                    ws.active.push(p);
                    ws.is_active[p] = true;
                    ws.mult.push(up);
                    ws.gn.extend_from_slice(&ws.hn);
                    if RELAXED {
                        ws.sign.push(sign_p);
                        ws.capped[p] = false;
                    }
                    break;
                }
                if RELAXED && t3 <= t1 {
                    // p's multiplier reached its cap before its row held:
                    // it pushes with the penalty from now on (or, a row
                    // taken back, with none), and the next row is taken.
                    ws.capped[p] = sign_p > 0.0;
                    break;
                }
                // Partial step: drop the blocking constraint and go on with p.
                let j = ws.active.remove(drop);
                ws.is_active[j] = false;
                if RELAXED {
                    // A row leaving at zero pushes with nothing, at its cap
                    // with the penalty (a row taken back: the other way round).
                    ws.capped[j] = to_cap == (ws.sign.remove(drop) > 0.0);
                }
                ws.mult.remove(drop);
                ws.gn.drain(drop * n..(drop + 1) * n);
                if !ws.chol.remove(drop) {
                    return GiResult::new(u, GiStatus::IterationLimit, iterations);
                }
            }
        }
    }
}

/// The solver's buffers, kept between solves by a projector so that a QP
/// allocates only its solution.
#[derive(Default)]
pub struct GiWorkspace {
    neg_a: Vec<f64>,
    active: Vec<usize>,
    is_active: Vec<bool>,
    /// Relaxed rows out of the active set at their multiplier's cap.
    capped: Vec<bool>,
    /// Each active row's sign: `-1` for a capped row taken back (its
    /// multiplier `mu = penalty - lambda`).
    sign: Vec<f64>,
    mult: Vec<f64>,
    /// `G^-1 n_j` of each active row, `n` entries each; the factor of
    /// `M = N' G^-1 N` is kept up to date as rows join and leave.
    gn: Vec<f64>,
    chol: IncrementalCholesky,
    slacks: Vec<f64>,
    /// The rows scanned first (see `solve_body`).
    focus: Vec<usize>,
    /// The hint's rows a hard QP starts with held (see `solve_body`).
    start: Vec<usize>,
    /// One axis of `G^-1 v` (see `ginv_mul`).
    col: Vec<f64>,
    cum: Vec<f64>,
    hn: Vec<f64>,
    z: Vec<f64>,
    rhs: Vec<f64>,
    /// `L^-1 rhs`, the new row of the factor when `p` joins.
    y: Vec<f64>,
    r: Vec<f64>,
}

impl GiWorkspace {
    fn reset(&mut self, n: usize, rows: usize) {
        self.neg_a.clear();
        self.active.clear();
        self.is_active.clear();
        self.is_active.resize(rows, false);
        self.capped.clear();
        self.capped.resize(rows, false);
        self.sign.clear();
        self.mult.clear();
        self.gn.clear();
        self.chol.reset(n.min(rows));
        self.slacks.clear();
        self.hn.resize(n, 0.0);
        self.z.resize(n, 0.0);
        self.rhs.clear();
        self.r.clear();
    }
}

impl GiProblem<'_> {
    /// Starts the iterations from the rows of `hint` held with equality,
    /// in one factorisation, instead of adding them one dual step at a time
    /// (each of which pays `O(q n)` for the step direction). `u` holds the
    /// unconstrained minimum `u0` on entry and the start on return.
    ///
    /// The dual method may start from any pair of an active set `A` and the
    /// minimum `u` of the QP with the rows of `A` held with equality, if
    /// their multipliers are non-negative (Goldfarb & Idnani's S-pair; the
    /// empty set with `u0` is one): every later step keeps the pair so, and
    /// the one minimum is reached whatever the start. The hint's rows join
    /// while they are independent of those already in (a dependent one
    /// would make `M = N' G^-1 N` singular); `lambda = M^-1 (b - N' u0)`;
    /// while a multiplier is negative, the rows of the negative ones leave
    /// and `lambda` is solved again (at worst down to the empty set); then
    /// `u = u0 + G^-1 N lambda`. `ws.cum` holds the prefix sums of `u0` on
    /// entry.
    #[inline(always)]
    fn warm_start(&self, ws: &mut GiWorkspace, hint: &[usize], u: &mut [f64]) {
        let n = self.n();
        for &j in hint {
            if ws.is_active[j] {
                continue;
            }
            let row = &self.rows[j];
            ws.y.clear();
            ws.y.extend(ws.active.iter().map(|&k| self.m_entry(&self.rows[k], row)));
            ws.chol.forward(&mut ws.y);
            if ws.chol.push_forwarded(&ws.y, self.m_diag(j)) {
                ws.active.push(j);
                ws.is_active[j] = true;
            }
        }
        if ws.active.is_empty() {
            return;
        }
        loop {
            // b_A - N_A' u0, then M^-1 of it.
            ws.r.clear();
            ws.r.extend(ws.active.iter().map(|&k| -self.slack(k, u, &ws.cum)));
            ws.chol.forward(&mut ws.r);
            ws.chol.backward(&mut ws.r);
            // Every row of a negative multiplier leaves at once, and the
            // rest are solved again until none is negative: any set whose
            // multipliers are all non-negative is a start. (Dropping only
            // the most negative re-solved once for every row that left.)
            let mut dropped = false;
            for k in (0..ws.r.len()).rev() {
                // A relaxed row's multiplier above its cap is out of the box
                // as a negative one is.
                if ws.r[k] >= 0.0 && self.cap(ws.active[k]).is_none_or(|c| ws.r[k] <= c) {
                    continue;
                }
                dropped = true;
                ws.is_active[ws.active.remove(k)] = false;
                if !ws.chol.remove(k) {
                    // A vanishing pivot: start cold instead.
                    for &k in &ws.active {
                        ws.is_active[k] = false;
                    }
                    ws.active.clear();
                    ws.chol.reset(n.min(self.rows.len()));
                    return;
                }
            }
            if !dropped {
                break;
            }
            if ws.active.is_empty() {
                return;
            }
        }
        for (&j, &l) in ws.active.iter().zip(&ws.r) {
            self.ginv_row(&self.rows[j], &mut ws.hn);
            for (ui, hi) in u.iter_mut().zip(&ws.hn) {
                *ui += l * hi;
            }
            ws.gn.extend_from_slice(&ws.hn);
        }
        ws.mult.clone_from(&ws.r);
        ws.sign.resize(ws.active.len(), 1.0);
    }

    /// The most violated row that is not active, if one is violated beyond
    /// the tolerance; every such row into `violated`.
    #[inline(always)]
    fn violated(&self, slacks: &[f64], is_active: &[bool], violated: &mut Vec<usize>) -> Option<usize> {
        violated.clear();
        let mut p = None;
        let mut worst = 0.0;
        for (i, s) in slacks.iter().enumerate() {
            if *s < 0.0 && !is_active[i] && *s < -violation_tolerance(self.b[i]) {
                violated.push(i);
                if *s < worst {
                    worst = *s;
                    p = Some(i);
                }
            }
        }
        p
    }

    /// The most violated of the rows `among` that are not active, if one is
    /// violated beyond the tolerance; `cum` holds the prefix sums of `u`.
    #[inline(always)]
    fn most_violated_of(
        &self,
        among: &[usize],
        u: &[f64],
        cum: &[f64],
        is_active: &[bool],
        capped: &[bool],
    ) -> Option<usize> {
        let mut p = None;
        let mut worst = 0.0;
        for &j in among {
            if is_active[j] {
                continue;
            }
            let s = self.slack(j, u, cum);
            let s = if capped[j] { -s } else { s };
            if s < worst && s < -violation_tolerance(self.b[j]) {
                worst = s;
                p = Some(j);
            }
        }
        p
    }

    /// The solution once every row holds. An active control bound holds
    /// with equality: it is set exactly, so that rounding cannot leave `|u|`
    /// a hair above the bound.
    fn solved(&self, mut u: Vec<f64>, active: &[usize], iterations: u32) -> GiResult {
        for &j in active {
            if let GiRow::Control { index, sign } = self.rows[j] {
                u[index] = sign * self.b[j];
            }
        }
        GiResult::new(u, GiStatus::Solved, iterations)
    }
}

impl GiResult {
    fn new(u: Vec<f64>, status: GiStatus, iterations: u32) -> Self {
        GiResult { u, status, iterations }
    }
}

/// How far below its right-hand side `b` a row's value may be and still hold.
fn violation_tolerance(b: f64) -> f64 {
    1e-10 * (1.0 + b.abs())
}

/// The dual step length: the first active multiplier to reach zero along
/// `-r`, and its index (infinite and `usize::MAX` when none does).
#[inline]
fn dual_step(mult: &[f64], r: &[f64]) -> (f64, usize) {
    let (mut t1, mut drop) = (f64::INFINITY, usize::MAX);
    for (k, rk) in r.iter().enumerate() {
        if *rk > 1e-12 {
            let t = mult[k] / rk;
            if t < t1 {
                t1 = t;
                drop = k;
            }
        }
    }
    (t1, drop)
}

impl GiProblem<'_> {
    /// [`dual_step`] with the relaxed rows' caps: the first active
    /// multiplier to reach zero, or a relaxed one its cap, along `-r`; its
    /// index, and whether it reached the cap.
    #[inline]
    fn bounded_dual_step(&self, mult: &[f64], r: &[f64], active: &[usize]) -> (f64, usize, bool) {
        let (mut t1, mut drop, mut to_cap) = (f64::INFINITY, usize::MAX, false);
        for (k, rk) in r.iter().enumerate() {
            let (t, cap) = if *rk > 1e-12 {
                (mult[k] / rk, false)
            } else if *rk < -1e-12 {
                match self.cap(active[k]) {
                    Some(c) => (((c - mult[k]) / -rk).max(0.0), true),
                    None => continue,
                }
            } else {
                continue;
            };
            if t < t1 {
                (t1, drop, to_cap) = (t, k, cap);
            }
        }
        (t1, drop, to_cap)
    }
}

/// `x' y` in four interleaved partial sums (entry `4j + k` into the
/// `k`-th), then `(s0 + s1) + (s2 + s3)` and the tail: four independent
/// chains of additions where a sum in order is one chain as long as the
/// vectors (the triangular solves' rows are short and many, each waiting
/// on the last).
#[inline(always)]
fn dot4(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len().min(y.len());
    let (xc, yc) = (x[..n].chunks_exact(4), y[..n].chunks_exact(4));
    let tail: f64 = xc.remainder().iter().zip(yc.remainder()).map(|(a, b)| a * b).sum();
    let mut acc = [0.0f64; 4];
    for (a, b) in xc.zip(yc) {
        for k in 0..4 {
            acc[k] += a[k] * b[k];
        }
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// A lower Cholesky factor that grows by one row at a time, its rows in
/// one buffer at a fixed stride (row `i` holds `i + 1` entries from
/// `i * stride`): every sweep of the solves and updates reads a row
/// contiguously (rows kept as separate vectors made the back substitution,
/// which walks a column, chase a pointer per entry; measured, the change
/// bought no projection time, but it allocates no row per push).
#[derive(Default)]
struct IncrementalCholesky {
    stride: usize,
    q: usize,
    l: Vec<f64>,
    /// `1 / L_ii`: the solves multiply where they divided (a division's
    /// latency, several multiplications', sat on the chain of every row).
    inv: Vec<f64>,
    /// Scratch for the new row.
    new_row: Vec<f64>,
}

impl IncrementalCholesky {
    /// Room for factors of up to `capacity` rows.
    #[cfg(test)]
    fn with_capacity(capacity: usize) -> Self {
        IncrementalCholesky {
            stride: capacity.max(1),
            q: 0,
            l: Vec::new(),
            inv: Vec::new(),
            new_row: Vec::with_capacity(capacity.max(1)),
        }
    }

    /// Empties the factor, with room for `capacity` rows (the buffer kept).
    fn reset(&mut self, capacity: usize) {
        self.q = 0;
        self.inv.clear();
        if self.stride < capacity.max(1) {
            self.stride = capacity.max(1);
            self.l.clear();
        }
    }

    #[cfg(test)]
    fn len(&self) -> usize {
        self.q
    }

    fn row(&self, i: usize) -> &[f64] {
        &self.l[i * self.stride..i * self.stride + i + 1]
    }

    /// Adds the row/column `[col; diag]` of M; false when M stops being positive definite.
    #[cfg(test)]
    fn push(&mut self, col: &[f64], diag: f64) -> bool {
        let mut y = col.to_vec();
        self.forward(&mut y);
        self.push_forwarded(&y, diag)
    }

    /// [`push`](Self::push) given `y = L^-1 col` (the forward half of
    /// `M x = col`, which the dual step has just computed for the
    /// same column: the new row of `L` is `y`, its pivot `sqrt(diag - |y|^2)`).
    #[inline]
    fn push_forwarded(&mut self, y: &[f64], diag: f64) -> bool {
        let q = self.q;
        debug_assert_eq!(y.len(), q);
        if q + 1 > self.stride {
            // More rows than planned: re-lay the buffer at a wider stride.
            let wider = (2 * self.stride).max(q + 1);
            let mut l = vec![0.0; wider * (q + 1)];
            for i in 0..q {
                l[i * wider..i * wider + i + 1].copy_from_slice(self.row(i));
            }
            self.l = l;
            self.stride = wider;
        }
        let mut new_row = std::mem::take(&mut self.new_row);
        new_row.clear();
        new_row.extend_from_slice(y);
        let d = diag - dot4(&new_row, &new_row);
        if d <= 1e-13 * diag.abs().max(1e-300) {
            self.new_row = new_row;
            return false;
        }
        let pivot = d.sqrt();
        new_row.push(pivot);
        debug_assert_eq!(self.inv.len(), q);
        self.inv.push(1.0 / pivot);
        let start = q * self.stride;
        if self.l.len() < start + self.stride {
            self.l.resize(start + self.stride, 0.0);
        }
        self.l[start..start + q + 1].copy_from_slice(&new_row);
        self.new_row = new_row;
        self.q += 1;
        true
    }

    /// Removes row and column `k` of M: row `k` of L goes, and Givens
    /// rotations of neighbouring columns make the rest triangular again
    /// (O(q^2), where refactoring would be O(q^3)); false when a pivot
    /// vanishes.
    #[inline]
    fn remove(&mut self, k: usize) -> bool {
        let s = self.stride;
        // Rows after k move up one, keeping their entries: row i >= k then
        // has one entry too many, at column i + 1.
        for i in k + 1..self.q {
            self.l.copy_within(i * s..i * s + i + 1, (i - 1) * s);
        }
        self.q -= 1;
        let q = self.q;
        for c in k..q {
            let (a, b) = (self.l[c * s + c], self.l[c * s + c + 1]);
            // Entries of a factor of M, far from overflowing: no `hypot`.
            let rr = (a * a + b * b).sqrt();
            if rr.is_nan() || rr <= 1e-150 {
                return false;
            }
            let (cs, sn) = (a / rr, b / rr);
            for r in c..q {
                let (x, y) = (self.l[r * s + c], self.l[r * s + c + 1]);
                self.l[r * s + c] = cs * x + sn * y;
                self.l[r * s + c + 1] = -sn * x + cs * y;
            }
        }
        self.inv.truncate(k);
        for i in k..q {
            self.inv.push(1.0 / self.l[i * s + i]);
        }
        true
    }

    /// Refactors M of size q from its lower entries `m(a, b)`, b <= a.
    #[cfg(test)]
    fn rebuild(&mut self, q: usize, m: impl Fn(usize, usize) -> f64) -> bool {
        self.q = 0;
        self.inv.clear();
        for a in 0..q {
            let col: Vec<f64> = (0..a).map(|b| m(a, b)).collect();
            if !self.push(&col, m(a, a)) {
                return false;
            }
        }
        true
    }

    /// `L y = b` in place, by rows: the first half of solving `M x = b`
    /// (then [`backward`](Self::backward)).
    #[inline]
    fn forward(&self, b: &mut [f64]) {
        for i in 0..self.q {
            let s = b[i] - dot4(&self.row(i)[..i], &b[..i]);
            b[i] = s * self.inv[i];
        }
    }

    /// `L' x = y` in place, by rows of `L` (each solved entry taken out of
    /// the ones above it).
    #[inline]
    fn backward(&self, b: &mut [f64]) {
        let q = self.q;
        for i in (0..q).rev() {
            let r = self.row(i);
            let x = b[i] * self.inv[i];
            b[i] = x;
            for (bk, lk) in b[..i].iter_mut().zip(&r[..i]) {
                *bk -= lk * x;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Numbers uniform in `[-0.5, 0.5)` from `seed` (a 64-bit LCG).
    fn uniform(seed: u64) -> impl FnMut() -> f64 {
        let mut rng = seed;
        move || {
            rng = rng.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (rng >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        }
    }

    #[test]
    fn factor_inverts_the_condensed_hessian() {
        let f = Factor::new(8, 0.1, 1.0, 0.1);
        let h = 8;
        for i in 0..h {
            for j in 0..h {
                let mut s = 0.0;
                for k in 0..h {
                    let g = 1.0 * 0.01 * (h - i.max(k)) as f64 + if i == k { 0.1 } else { 0.0 };
                    s += g * f.ginv[k * h + j];
                }
                assert!((s - if i == j { 1.0 } else { 0.0 }).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn table_inner_products_match_the_images() {
        // n_a' G^-1 n_b from the tables equals n_a' (G^-1 n_b) computed in full.
        let f = Factor::new(6, 0.2, 1.0, 0.1);
        let rows = vec![
            GiRow::Control { index: 0, sign: 1.0 },
            GiRow::Control { index: 7, sign: -1.0 },
            GiRow::Control { index: 4, sign: 1.0 },
            GiRow::Position {
                step: 3,
                normal: [0.6, -0.8, 0.0],
            },
            GiRow::Position {
                step: 6,
                normal: [-0.28, 0.96, 0.0],
            },
            GiRow::Position {
                step: 1,
                normal: [1.0, 0.0, 0.0],
            },
        ];
        let (a, b) = (vec![0.0; 12], vec![0.0; rows.len()]);
        let gp = GiProblem {
            factor: &f,
            dim: 2,
            a: &a,
            rows: &rows,
            b: &b,
            relax: None,
        };
        let mut img = vec![0.0; 12];
        for ra in &rows {
            for rb in &rows {
                gp.ginv_row(rb, &mut img);
                let full = gp.dot_row(ra, &img);
                let table = gp.m_entry(ra, rb);
                assert!(
                    (full - table).abs() < 1e-12 * (1.0 + full.abs()),
                    "{ra:?} {rb:?}: {full} vs {table}"
                );
            }
        }
    }

    #[test]
    fn removing_a_row_of_the_factor_equals_refactoring() {
        // A random SPD M = A A' + I, 7 x 7 and 13 x 13 (rows shorter and
        // longer than the solves' four partial sums); drop each index in
        // turn; the factor's rows and its solves (through the kept inverse
        // pivots) are those of a fresh factor.
        let mut next = uniform(12345);
        for q in [7, 13] {
            removing_equals_refactoring(q, &mut next);
        }
    }

    fn removing_equals_refactoring(q: usize, next: &mut impl FnMut() -> f64) {
        let a: Vec<f64> = (0..q * q).map(|_| next()).collect();
        let rhs: Vec<f64> = (0..q).map(|_| next()).collect();
        let m = |i: usize, j: usize| {
            (0..q).map(|k| a[i * q + k] * a[j * q + k]).sum::<f64>() + if i == j { 1.0 } else { 0.0 }
        };
        for k in 0..q {
            let mut down = IncrementalCholesky::with_capacity(3);
            assert!(down.rebuild(q, m));
            assert!(down.remove(k));
            let keep: Vec<usize> = (0..q).filter(|&i| i != k).collect();
            let mut fresh = IncrementalCholesky::default();
            assert!(fresh.rebuild(q - 1, |x, y| m(keep[x], keep[y])));
            assert_eq!(down.len(), fresh.len());
            for (r1, r2) in (0..down.len()).map(|i| (down.row(i), fresh.row(i))) {
                for (x, y) in r1.iter().zip(r2) {
                    assert!((x - y).abs() < 1e-12, "drop {k}: {r1:?} vs {r2:?}");
                }
            }
            let (mut x1, mut x2) = (rhs[..q - 1].to_vec(), rhs[..q - 1].to_vec());
            for (f, x) in [(&down, &mut x1), (&fresh, &mut x2)] {
                f.forward(x);
                f.backward(x);
            }
            // M x = rhs solved: the kept M's rows times x give rhs back.
            for (i, &ki) in keep.iter().enumerate() {
                let mx: f64 = keep.iter().zip(&x1).map(|(&kj, x)| m(ki, kj) * x).sum();
                assert!((mx - rhs[i]).abs() < 1e-10, "q {q}, drop {k}: row {i}");
                assert!((x1[i] - x2[i]).abs() < 1e-10, "q {q}, drop {k}: {x1:?} vs {x2:?}");
            }
        }
    }

    #[test]
    fn box_constrained_minimum() {
        // min 1/2 u'Gu - 10 * sum(u) s.t. u <= 1: the bound is active everywhere.
        let f = Factor::new(4, 0.1, 1.0, 1.0);
        let a = vec![-10.0; 4];
        let rows: Vec<GiRow> = (0..4).map(|i| GiRow::Control { index: i, sign: -1.0 }).collect();
        let b = vec![-1.0; 4];
        let r = GiProblem {
            factor: &f,
            dim: 1,
            a: &a,
            rows: &rows,
            b: &b,
            relax: None,
        }
        .solve(100);
        assert_eq!(r.status, GiStatus::Solved);
        for u in &r.u {
            assert!((u - 1.0).abs() < 1e-9, "{:?}", r.u);
        }
    }

    #[test]
    fn hinted_solves_in_a_reused_workspace_reach_the_same_minimum() {
        // Random QPs of two sizes through one workspace, each solved plainly
        // and with hints (rows tight at the plain solution, the same with
        // inactive rows mixed in, and inactive rows only): one minimum.
        let mut next = uniform(99);
        let mut ws = GiWorkspace::default();
        let mut hinted_active = 0;
        let (mut plain_iterations, mut warm_iterations) = (0, 0);
        for trial in 0..40 {
            let (h, dim) = if trial % 2 == 0 { (12, 2) } else { (7, 3) };
            let f = Factor::new(h, 0.1, 1.0, 0.1);
            let a: Vec<f64> = (0..h * dim).map(|_| 20.0 * next()).collect();
            let mut rows = Vec::new();
            let mut b = Vec::new();
            for i in 0..h * dim {
                for sign in [1.0, -1.0] {
                    rows.push(GiRow::Control { index: i, sign });
                    b.push(-1.0);
                }
            }
            for _ in 0..15 {
                let mut normal = [0.0; 3];
                normal[..dim].iter_mut().for_each(|x| *x = next());
                let step = 1 + ((next() + 0.5) * h as f64) as usize % h;
                rows.push(GiRow::Position { step, normal });
                b.push(-0.05 * (next() + 0.5)); // u = 0 is feasible
            }
            let qp = GiProblem {
                factor: &f,
                dim,
                a: &a,
                rows: &rows,
                b: &b,
                relax: None,
            };
            let plain = qp.solve(2000);
            assert_eq!(plain.status, GiStatus::Solved, "trial {trial}");
            let mut tight = Vec::new();
            qp.tight_rows(&mut ws, &plain.u, 1e-9, &mut tight);
            let loose: Vec<usize> = (0..rows.len()).filter(|j| !tight.contains(j)).collect();
            hinted_active += tight.len();
            let mixed: Vec<usize> = tight.iter().chain(loose.iter().step_by(3)).copied().collect();
            plain_iterations += plain.iterations;
            for (which, hint) in [&tight, &mixed, &loose].into_iter().enumerate() {
                let r = qp.solve_in(&mut ws, hint, 2000);
                assert_eq!(r.status, GiStatus::Solved, "trial {trial}");
                if which == 0 {
                    warm_iterations += r.iterations;
                }
                for (x, y) in r.u.iter().zip(&plain.u) {
                    assert!((x - y).abs() < 1e-8, "trial {trial}: {x} vs {y}");
                }
            }
        }
        // The QPs have active rows for the hints to find.
        assert!(hinted_active > 40, "{hinted_active}");
        // Started from the rows tight at the minimum, the solves take
        // (nearly) no dual step: the warm start holds them all at once.
        assert!(
            4 * warm_iterations < plain_iterations,
            "{warm_iterations} dual steps warm against {plain_iterations} plain"
        );
    }

    #[test]
    fn the_avx2_and_the_portable_solves_agree_bit_for_bit() {
        let f = Factor::new(16, 0.1, 1.0, 0.1);
        let mut next = uniform(7);
        let a: Vec<f64> = (0..32).map(|_| 30.0 * next()).collect();
        let mut rows = Vec::new();
        let mut b = Vec::new();
        for i in 0..32 {
            for sign in [1.0, -1.0] {
                rows.push(GiRow::Control { index: i, sign });
                b.push(-1.0);
            }
        }
        for k in 1..=16 {
            rows.push(GiRow::Position {
                step: k,
                normal: [next(), next(), 0.0],
            });
            b.push(-0.02);
        }
        let qp = GiProblem {
            factor: &f,
            dim: 2,
            a: &a,
            rows: &rows,
            b: &b,
            relax: None,
        };
        let (mut w1, mut w2) = (GiWorkspace::default(), GiWorkspace::default());
        let fast = qp.solve_in(&mut w1, &[], 1000);
        let plain = qp.solve_in_portable(&mut w2, &[], 1000);
        assert_eq!(fast.status, GiStatus::Solved);
        assert!(fast.iterations > 3, "{}", fast.iterations);
        assert_eq!(fast.iterations, plain.iterations);
        assert_eq!(fast.u, plain.u);
        // Warm-started from part of the active set and a few other rows.
        let mut hint = Vec::new();
        qp.tight_rows(&mut w1, &fast.u, 1e-9, &mut hint);
        hint.truncate(hint.len() / 2);
        hint.extend([0, 3, 70]);
        let fast = qp.solve_in(&mut w1, &hint, 1000);
        let plain = qp.solve_in_portable(&mut w2, &hint, 1000);
        assert_eq!(fast.status, GiStatus::Solved);
        assert_eq!(fast.iterations, plain.iterations);
        assert_eq!(fast.u, plain.u);
    }

    #[test]
    fn contradictory_rows_are_infeasible() {
        let f = Factor::new(3, 0.1, 1.0, 1.0);
        let a = vec![0.0; 3];
        let rows = vec![
            GiRow::Control { index: 0, sign: 1.0 },
            GiRow::Control { index: 0, sign: -1.0 },
        ];
        let b = vec![1.0, 0.0]; // u0 >= 1 and u0 <= 0
        let r = GiProblem {
            factor: &f,
            dim: 1,
            a: &a,
            rows: &rows,
            b: &b,
            relax: None,
        }
        .solve(100);
        assert_eq!(r.status, GiStatus::Infeasible);
    }

    /// The gradient `G u + a`, with `G = wp dt^2 L'L + wu I` per axis.
    fn gradient(h: usize, dim: usize, dt: f64, wp: f64, wu: f64, a: &[f64], u: &[f64]) -> Vec<f64> {
        let mut grad = a.to_vec();
        for ax in 0..dim {
            for i in 0..h {
                for j in 0..h {
                    let g = wp * dt * dt * (h - i.max(j)) as f64 + if i == j { wu } else { 0.0 };
                    grad[i * dim + ax] += g * u[j * dim + ax];
                }
            }
        }
        grad
    }

    /// The optimality conditions of the L1 least-violation QP at `u`, to
    /// `tol`: every hard row holds; with each row's value `v_j = n_j' u - b_j`,
    /// `G u + a = sum_j lambda_j n_j` for multipliers `lambda_j = 0` where
    /// `v_j > 0`, `= penalty` on a violated relaxed row, and on the rows
    /// that hold with equality `>= 0` (and `<= penalty` if relaxed), those
    /// found by least squares. The largest residual.
    fn l1_optimality_residual(qp: &GiProblem, u: &[f64], penalty: f64, tol: f64) -> f64 {
        let (h, dim, dt) = (qp.factor.horizon, qp.dim, qp.factor.dt);
        let n = h * dim;
        let from = qp.relax.map_or(qp.rows.len(), |r| r.from);
        let image = |row: &GiRow| {
            // n_j as a vector over the controls.
            let mut v = vec![0.0; n];
            for (k, x) in v.iter_mut().enumerate() {
                let mut e = vec![0.0; n];
                e[k] = 1.0;
                *x = qp.dot_row(row, &e);
            }
            v
        };
        let mut residual = gradient(h, dim, dt, qp.factor.wp, qp.factor.wu, qp.a, u);
        let mut tight = Vec::new();
        for (j, row) in qp.rows.iter().enumerate() {
            let v = qp.dot_row(row, u) - qp.b[j];
            if v.abs() <= tol {
                tight.push((j, image(row)));
            } else if v < 0.0 {
                assert!(j >= from, "hard row {j} broken by {v}");
                for (r, x) in residual.iter_mut().zip(image(row)) {
                    *r -= penalty * x;
                }
            }
        }
        // The tight rows' multipliers: min |residual - N lambda|, by the
        // normal equations.
        let q = tight.len();
        let mut m = vec![0.0; q * q];
        let mut rhs = vec![0.0; q];
        for (a, (_, na)) in tight.iter().enumerate() {
            rhs[a] = dot(na, &residual);
            for (b, (_, nb)) in tight.iter().enumerate() {
                m[a * q + b] = dot(na, nb);
            }
        }
        let lambda = if q > 0 {
            let l = cholesky(&m, q).expect("independent tight rows");
            chol_solve(&l, q, &mut rhs);
            rhs
        } else {
            Vec::new()
        };
        let mut worst = 0.0f64;
        for ((j, nj), l) in tight.iter().zip(&lambda) {
            worst = worst.max(-l);
            if *j >= from {
                worst = worst.max(l - penalty);
            }
            for (r, x) in residual.iter_mut().zip(nj) {
                *r -= l * x;
            }
        }
        residual.iter().fold(worst, |w, r| w.max(r.abs()))
    }

    fn dot(x: &[f64], y: &[f64]) -> f64 {
        x.iter().zip(y).map(|(a, b)| a * b).sum()
    }

    /// Random least-violation QPs: a control box that sometimes binds,
    /// position rows of which some contradict each other, penalties from
    /// one that rarely holds a row to one that holds all it can; solved
    /// cold and from hints (rows tight at the solution, others, both):
    /// always solved, and the optimality conditions of the L1 problem hold
    /// (multipliers in `[0, penalty]`; this fails when a row at its cap is
    /// not taken back once `u` has passed it, or a cap is stepped over).
    #[test]
    fn relaxed_rows_reach_the_least_violation_minimum() {
        let mut next = uniform(2024);
        let mut ws = GiWorkspace::default();
        let (mut capped, mut at_box, mut hard_infeasible) = (0, 0, 0);
        for trial in 0..60 {
            let (h, dim) = if trial % 2 == 0 { (10, 2) } else { (6, 3) };
            let (dt, wp, wu) = (0.1, 1.0, 0.1);
            let f = Factor::new(h, dt, wp, wu);
            let a: Vec<f64> = (0..h * dim).map(|_| 2.0 * next()).collect();
            let u_max = if trial % 3 == 0 { 1.0 } else { 5.0 };
            let mut rows = Vec::new();
            let mut b = Vec::new();
            for i in 0..h * dim {
                for sign in [1.0, -1.0] {
                    rows.push(GiRow::Control { index: i, sign });
                    b.push(-u_max);
                }
            }
            let from = rows.len();
            for _ in 0..12 {
                let mut normal = [0.0; 3];
                for x in normal.iter_mut().take(dim) {
                    *x = next();
                }
                let len = normal.iter().map(|x| x * x).sum::<f64>().sqrt();
                normal.iter_mut().for_each(|x| *x /= len);
                let step = 1 + ((next() + 0.5) * h as f64) as usize % h;
                let rhs = 0.4 * next() + 0.1;
                rows.push(GiRow::Position { step, normal });
                b.push(rhs);
                if next() > 0.1 {
                    // Its opposite, a little way off: contradictory.
                    rows.push(GiRow::Position {
                        step,
                        normal: normal.map(|x| -x),
                    });
                    b.push(-rhs + 0.05 + 0.2 * (next() + 0.5));
                }
            }
            let hard = GiProblem {
                factor: &f,
                dim,
                a: &a,
                rows: &rows,
                b: &b,
                relax: None,
            }
            .solve(10_000);
            hard_infeasible += (hard.status == GiStatus::Infeasible) as usize;
            for penalty in [0.05, 1.0, 1e3] {
                let qp = GiProblem {
                    factor: &f,
                    dim,
                    a: &a,
                    rows: &rows,
                    b: &b,
                    relax: Some(Relax { from, penalty }),
                };
                let cold = qp.solve_in(&mut ws, &[], 10_000);
                assert_eq!(cold.status, GiStatus::Solved, "trial {trial}, penalty {penalty}");
                let res = l1_optimality_residual(&qp, &cold.u, penalty, 1e-9);
                assert!(res < 1e-7, "trial {trial}, penalty {penalty}: residual {res}");
                let values: Vec<f64> = (0..rows.len()).map(|j| qp.dot_row(&rows[j], &cold.u) - b[j]).collect();
                capped += values[from..].iter().filter(|v| **v < -1e-9).count();
                at_box += values[..from].iter().filter(|v| v.abs() < 1e-9).count();
                let tight: Vec<usize> = (0..rows.len()).filter(|&j| values[j].abs() < 1e-9).collect();
                let others: Vec<usize> = (from..rows.len()).filter(|j| j % 3 == 0).collect();
                let both: Vec<usize> = tight.iter().chain(&others).copied().collect();
                for hint in [&tight, &others, &both] {
                    let warm = qp.solve_in(&mut ws, hint, 10_000);
                    assert_eq!(warm.status, GiStatus::Solved);
                    let d = warm
                        .u
                        .iter()
                        .zip(&cold.u)
                        .map(|(x, y)| (x - y).abs())
                        .fold(0.0, f64::max);
                    assert!(d < 1e-7, "trial {trial}, penalty {penalty}: hinted {d} away");
                }
            }
        }
        // The cases the test is for did come up.
        assert!(hard_infeasible >= 20, "only {hard_infeasible} contradictory QPs");
        assert!(capped >= 50, "only {capped} violated relaxed rows");
        assert!(at_box >= 20, "only {at_box} binding box rows");
    }

    /// Hand-solved cases of one control `u`, `g = wp dt^2 + wu`, `u0 = 2`:
    /// the relaxed row `-dt u >= 0` (penalty `c`) against the hard box
    /// `u <= 1`: the minimum of `g/2 u^2 - 2 g u + c dt max(0, u)` is
    /// `u = 2 - c dt / g` (clipped to 1; 0 once `c dt >= 2 g`): the relaxed
    /// row's multiplier reaches its cap with the box row active (which then
    /// leaves), or holds below it. Then the row capped first and taken back:
    /// `-50 dt u >= 0` (most violated, joins first and reaches its cap at a
    /// small penalty) and the hard `u <= -0.5`, which pulls `u` past it:
    /// `u = -0.5` with the relaxed row's multiplier back at zero.
    #[test]
    fn relaxed_rows_reach_hand_solved_minima() {
        let (dt, wp, wu) = (0.1, 1.0, 0.1);
        let f = Factor::new(1, dt, wp, wu);
        let g = wp * dt * dt + wu;
        let a = vec![-2.0 * g];
        let rows = vec![
            GiRow::Control { index: 0, sign: -1.0 },
            GiRow::Position {
                step: 1,
                normal: [-1.0, 0.0, 0.0],
            },
        ];
        let b = vec![-1.0, 0.0];
        for penalty in [0.5, 1.5, 2.0, 10.0, 1e3] {
            let qp = GiProblem {
                factor: &f,
                dim: 1,
                a: &a,
                rows: &rows,
                b: &b,
                relax: Some(Relax { from: 1, penalty }),
            };
            let expected = (2.0 - penalty * dt / g).clamp(0.0, 1.0);
            for hint in [vec![], vec![0], vec![1], vec![0, 1]] {
                let r = qp.solve_in(&mut GiWorkspace::default(), &hint, 100);
                assert_eq!(r.status, GiStatus::Solved);
                assert!(
                    (r.u[0] - expected).abs() < 1e-9,
                    "penalty {penalty}, hint {hint:?}: {} against {expected}",
                    r.u[0]
                );
            }
        }
        let rows = vec![
            GiRow::Control { index: 0, sign: -1.0 },
            GiRow::Position {
                step: 1,
                normal: [-50.0, 0.0, 0.0],
            },
        ];
        let b = vec![0.5, 0.0];
        let qp = GiProblem {
            factor: &f,
            dim: 1,
            a: &a,
            rows: &rows,
            b: &b,
            relax: Some(Relax { from: 1, penalty: 0.01 }),
        };
        let r = qp.solve_in(&mut GiWorkspace::default(), &[], 100);
        assert_eq!(r.status, GiStatus::Solved);
        assert!((r.u[0] + 0.5).abs() < 1e-9, "{} against -0.5", r.u[0]);
        assert!(l1_optimality_residual(&qp, &r.u, 0.01, 1e-9) < 1e-9);
    }
}
