//! The structured QP's incremental Cholesky factor of the active set's Gram
//! matrix `M = N' G^-1 N` (`qp.rs`, `IncrementalCholesky`, private: copied
//! here verbatim as the baseline) against nalgebra's `Cholesky` with
//! `insert_column` / `remove_column` / `rank_one_update` / `solve_mut`, at the
//! active-set sizes the projection sees (q = 1..40 rows; the QP has
//! `H * dim` = 64 (2D) or 96 (3D) controls, which only sets the rows' length).
//!
//! Per operation (`push`: a row joins a factor of q - 1 rows; `remove`: row k
//! of q leaves; `solve`: `M x = b` of size q) and the whole Goldfarb-Idnani
//! pattern (`sequence`: q rows join one by one, each after a solve, and one of
//! every four joins is followed by a removal and a solve).
//!
//! `cargo bench -p petrel-core --bench cholesky`

use criterion::{black_box, criterion_group, criterion_main, BatchSize, Criterion};
use nalgebra::{Cholesky, DMatrix, DVector, Dyn};
use rand::{Rng, SeedableRng};

// ---- qp.rs at 2e98f61, verbatim ----

/// A lower Cholesky factor that grows by one row at a time.
#[derive(Default, Clone)]
struct IncrementalCholesky {
    /// Row-major rows of increasing length.
    rows: Vec<Vec<f64>>,
}

impl IncrementalCholesky {
    /// Adds the row/column `[col; diag]` of M; false when M stops being positive definite.
    fn push(&mut self, col: &[f64], diag: f64) -> bool {
        let q = self.rows.len();
        let mut l = vec![0.0; q + 1];
        for i in 0..q {
            let mut s = col[i];
            for k in 0..i {
                s -= self.rows[i][k] * l[k];
            }
            l[i] = s / self.rows[i][i];
        }
        let d = diag - l[..q].iter().map(|x| x * x).sum::<f64>();
        if d <= 1e-13 * diag.abs().max(1e-300) {
            return false;
        }
        l[q] = d.sqrt();
        self.rows.push(l);
        true
    }

    /// Removes row and column `k` of M: row `k` of L goes, and Givens
    /// rotations of neighbouring columns make the rest triangular again
    /// (O(q^2), where refactoring would be O(q^3)); false when a pivot
    /// vanishes.
    fn remove(&mut self, k: usize) -> bool {
        self.rows.remove(k);
        let q = self.rows.len();
        // Rows i >= k now have one entry too many, at column i + 1.
        for c in k..q {
            let (a, b) = (self.rows[c][c], self.rows[c][c + 1]);
            let rr = a.hypot(b);
            if rr.is_nan() || rr <= 1e-150 {
                return false;
            }
            let (cs, sn) = (a / rr, b / rr);
            for row in self.rows[c..].iter_mut() {
                let (x, y) = (row[c], row[c + 1]);
                row[c] = cs * x + sn * y;
                row[c + 1] = -sn * x + cs * y;
            }
            self.rows[c].truncate(c + 1);
        }
        true
    }

    /// Solves `M x = b` in place.
    fn solve(&self, b: &mut [f64]) {
        let q = self.rows.len();
        for i in 0..q {
            let mut s = b[i];
            for k in 0..i {
                s -= self.rows[i][k] * b[k];
            }
            b[i] = s / self.rows[i][i];
        }
        for i in (0..q).rev() {
            let mut s = b[i];
            for k in i + 1..q {
                s -= self.rows[k][i] * b[k];
            }
            b[i] = s / self.rows[i][i];
        }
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

// ---- the same operations with nalgebra ----

/// nalgebra's factor, grown and shrunk the way `IncrementalCholesky` is.
#[derive(Clone)]
struct Nalgebra {
    chol: Cholesky<f64, Dyn>,
}

impl Nalgebra {
    fn new() -> Self {
        Nalgebra {
            chol: Cholesky::new(DMatrix::zeros(0, 0)).expect("the empty matrix"),
        }
    }

    fn len(&self) -> usize {
        self.chol.l_dirty().nrows()
    }

    /// `insert_column` at the end, with the same positive-definiteness test.
    fn push(&mut self, col: &[f64], diag: f64) -> bool {
        let q = self.len();
        let mut c = DVector::zeros(q + 1);
        c.rows_mut(0, q).copy_from_slice(col);
        c[q] = diag;
        let next = self.chol.insert_column(q, c);
        let l = next.l_dirty()[(q, q)];
        // (NaN when M stops being positive definite.)
        if l.is_nan() || l * l <= 1e-13 * diag.abs().max(1e-300) {
            return false;
        }
        self.chol = next;
        true
    }

    fn remove(&mut self, k: usize) -> bool {
        self.chol = self.chol.remove_column(k);
        true
    }

    fn solve(&self, b: &mut DVector<f64>) {
        self.chol.solve_mut(b);
    }
}

/// A Gram matrix of 40 random rows of length n (`M = A A' / n + 0.05 I`),
/// well conditioned like the projection's.
fn gram(q: usize, n: usize) -> Vec<Vec<f64>> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(17);
    let a: Vec<Vec<f64>> = (0..q)
        .map(|_| (0..n).map(|_| rng.random_range(-1.0..1.0)).collect())
        .collect();
    (0..q)
        .map(|i| {
            (0..q)
                .map(|j| {
                    a[i].iter().zip(&a[j]).map(|(x, y)| x * y).sum::<f64>() / n as f64 + if i == j { 0.05 } else { 0.0 }
                })
                .collect()
        })
        .collect()
}

fn build_hand(m: &[Vec<f64>], q: usize) -> IncrementalCholesky {
    let mut f = IncrementalCholesky::default();
    for a in 0..q {
        assert!(f.push(&m[a][..a], m[a][a]));
    }
    f
}

fn build_nalgebra(m: &[Vec<f64>], q: usize) -> Nalgebra {
    let mut f = Nalgebra::new();
    for a in 0..q {
        assert!(f.push(&m[a][..a], m[a][a]));
    }
    f
}

/// The solver's pattern: row a joins after a solve against the active rows;
/// after every fourth join the row at a third of the set leaves (and is put
/// back at the end, as a row re-entering later), with a solve.
fn sequence_hand(m: &[Vec<f64>], q: usize) -> f64 {
    let mut f = IncrementalCholesky::default();
    let mut active: Vec<usize> = Vec::new();
    let mut r = Vec::with_capacity(q);
    let mut acc = 0.0;
    for a in 0..q {
        r.clear();
        r.extend(active.iter().map(|&j| m[a][j]));
        f.solve(&mut r);
        acc += r.iter().sum::<f64>();
        let col: Vec<f64> = active.iter().map(|&j| m[a][j]).collect();
        assert!(f.push(&col, m[a][a]));
        active.push(a);
        if a % 4 == 3 {
            let k = active.len() / 3;
            active.remove(k);
            assert!(f.remove(k));
            r.clear();
            r.extend(active.iter().map(|&j| m[a][j]));
            f.solve(&mut r);
            acc += r.iter().sum::<f64>();
        }
    }
    acc
}

fn sequence_nalgebra(m: &[Vec<f64>], q: usize) -> f64 {
    let mut f = Nalgebra::new();
    let mut active: Vec<usize> = Vec::new();
    let mut acc = 0.0;
    for a in 0..q {
        let mut r = DVector::from_iterator(active.len(), active.iter().map(|&j| m[a][j]));
        f.solve(&mut r);
        acc += r.sum();
        let col: Vec<f64> = active.iter().map(|&j| m[a][j]).collect();
        assert!(f.push(&col, m[a][a]));
        active.push(a);
        if a % 4 == 3 {
            let k = active.len() / 3;
            active.remove(k);
            assert!(f.remove(k));
            let mut r = DVector::from_iterator(active.len(), active.iter().map(|&j| m[a][j]));
            f.solve(&mut r);
            acc += r.sum();
        }
    }
    acc
}

fn bench(c: &mut Criterion) {
    let m = gram(41, 96);
    // The two agree (on the factor and on the sequence's solves).
    for q in [1, 7, 40] {
        let (h, n) = (build_hand(&m, q), build_nalgebra(&m, q));
        for i in 0..q {
            for j in 0..=i {
                assert!((h.rows[i][j] - n.chol.l_dirty()[(i, j)]).abs() < 1e-12);
            }
        }
        let (mut h2, mut n2) = (h.clone(), n.clone());
        assert!(h2.remove(q / 2) && n2.remove(q / 2));
        for i in 0..q - 1 {
            for j in 0..=i {
                assert!((h2.rows[i][j] - n2.chol.l_dirty()[(i, j)]).abs() < 1e-12);
            }
        }
    }
    for q in [5, 10, 20, 40] {
        let (a, b) = (sequence_hand(&m, q), sequence_nalgebra(&m, q));
        assert!((a - b).abs() < 1e-9 * (1.0 + a.abs()), "{a} vs {b}");
    }

    for q in [1usize, 5, 10, 20, 40] {
        let (hand, nal) = (build_hand(&m, q - 1), build_nalgebra(&m, q - 1));
        let col = &m[q - 1][..q - 1];
        let diag = m[q - 1][q - 1];
        c.bench_function(&format!("cholesky/push/q{q}/hand"), |b| {
            b.iter_batched_ref(|| hand.clone(), |f| f.push(black_box(col), diag), BatchSize::SmallInput)
        });
        c.bench_function(&format!("cholesky/push/q{q}/nalgebra_insert_column"), |b| {
            b.iter_batched_ref(|| nal.clone(), |f| f.push(black_box(col), diag), BatchSize::SmallInput)
        });
    }
    for q in [2usize, 5, 10, 20, 40] {
        let (hand, nal) = (build_hand(&m, q), build_nalgebra(&m, q));
        for (where_, k) in [("first", 0), ("middle", q / 2)] {
            c.bench_function(&format!("cholesky/remove_{where_}/q{q}/hand"), |b| {
                b.iter_batched_ref(|| hand.clone(), |f| f.remove(black_box(k)), BatchSize::SmallInput)
            });
            c.bench_function(&format!("cholesky/remove_{where_}/q{q}/nalgebra_remove_column"), |b| {
                b.iter_batched_ref(|| nal.clone(), |f| f.remove(black_box(k)), BatchSize::SmallInput)
            });
        }
        let rhs: Vec<f64> = (0..q).map(|i| m[i][0]).collect();
        c.bench_function(&format!("cholesky/solve/q{q}/hand"), |b| {
            b.iter_batched_ref(|| rhs.clone(), |x| hand.solve(black_box(x)), BatchSize::SmallInput)
        });
        c.bench_function(&format!("cholesky/solve/q{q}/nalgebra_solve_mut"), |b| {
            b.iter_batched_ref(
                || DVector::from_column_slice(&rhs),
                |x| nal.solve(black_box(x)),
                BatchSize::SmallInput,
            )
        });
        // A rank-one update of the whole factor (what remove_column does to
        // the trailing block), for reference: the hand-written code has none.
        let x = DVector::from_fn(q, |i, _| 0.1 * m[i][q.min(40)]);
        c.bench_function(&format!("cholesky/rank_one_update/q{q}/nalgebra"), |b| {
            b.iter_batched_ref(
                || nal.chol.clone(),
                |f| f.rank_one_update(black_box(&x), 1.0),
                BatchSize::SmallInput,
            )
        });
    }
    // `Factor::new`'s G^-1 (once per horizon, dt and weights).
    for h in [16usize, 32] {
        let (dt, wp, wu) = (0.1, 1.0, 0.1);
        let g: Vec<f64> = (0..h * h)
            .map(|ij| {
                let (i, j) = (ij / h, ij % h);
                wp * dt * dt * (h - i.max(j)) as f64 + if i == j { wu } else { 0.0 }
            })
            .collect();
        let gm = DMatrix::from_row_slice(h, h, &g);
        let (a, b) = (invert_spd(&g, h), gm.clone().cholesky().expect("spd").inverse());
        for i in 0..h {
            for j in 0..h {
                assert!((a[i * h + j] - b[(i, j)]).abs() < 1e-9 * (1.0 + b[(i, j)].abs()));
            }
        }
        c.bench_function(&format!("cholesky/invert_spd/h{h}/hand"), |bch| {
            bch.iter(|| invert_spd(black_box(&g), h))
        });
        c.bench_function(&format!("cholesky/invert_spd/h{h}/nalgebra"), |bch| {
            bch.iter(|| black_box(&gm).clone().cholesky().expect("spd").inverse())
        });
    }
    for q in [5usize, 10, 20, 40] {
        c.bench_function(&format!("cholesky/sequence/q{q}/hand"), |b| {
            b.iter(|| sequence_hand(black_box(&m), q))
        });
        c.bench_function(&format!("cholesky/sequence/q{q}/nalgebra"), |b| {
            b.iter(|| sequence_nalgebra(black_box(&m), q))
        });
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .warm_up_time(std::time::Duration::from_millis(500))
        .measurement_time(std::time::Duration::from_secs(2));
    targets = bench
}
criterion_main!(benches);
