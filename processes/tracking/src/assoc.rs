//! Association of tracks with detections: IoU, the fused cost of paper Eq. 6 and one global
//! optimum per frame (Algorithm 1 line 10).
//!
//! Gated pairs are infeasible. The solver returns the assignment that matches as many feasible
//! pairs as possible and, among those, has the least total cost: the result of SciPy's
//! `linear_sum_assignment` on a matrix whose gated entries are `+inf` (the paper's formulation),
//! where SciPy would refuse a matrix with no complete feasible assignment. The `lsap` crate (a
//! port of SciPy's Jonker-Volgenant solver) accepts only finite costs, so gated entries get a cost
//! larger than any sum of feasible ones and are dropped from the answer.
//!
//! The feasible pairs split the problem into independent components (a detection near one
//! cluster of fruit never competes with another cluster), each solved on its own: the answer is
//! the same, and a frame with 200 well-separated targets costs 200 trivial problems instead of
//! one 200 x 200 one.

use pepper_shared_types::PixelBox;

/// Intersection over union of two boxes (paper Eq. 4); 0 when the union is empty.
pub fn iou(a: &PixelBox, b: &PixelBox) -> f64 {
    let ix = (a.x_max_px.min(b.x_max_px) - a.x_min_px.max(b.x_min_px)).max(0.0) as f64;
    let iy = (a.y_max_px.min(b.y_max_px) - a.y_min_px.max(b.y_min_px)).max(0.0) as f64;
    let inter = ix * iy;
    let area = |p: &PixelBox| (p.width_px().max(0.0) as f64) * (p.height_px().max(0.0) as f64);
    let union = area(a) + area(b) - inter;
    if union > 0.0 && inter > 0.0 {
        inter / union
    } else {
        0.0
    }
}

/// A rows x cols cost matrix (rows = tracks, columns = detections) with a feasibility mask.
#[derive(Debug, Clone, Default)]
pub struct CostMatrix {
    rows: usize,
    cols: usize,
    /// Row-major; `None` = gated (infeasible).
    cost: Vec<Option<f64>>,
}

impl CostMatrix {
    /// An all-infeasible matrix; reuses the allocation.
    pub fn reset(&mut self, rows: usize, cols: usize) {
        self.rows = rows;
        self.cols = cols;
        self.cost.clear();
        self.cost.resize(rows * cols, None);
    }

    pub fn rows(&self) -> usize {
        self.rows
    }
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// Marks a pair feasible with a cost; non-finite costs stay infeasible.
    pub fn set(&mut self, row: usize, col: usize, cost: f64) {
        if cost.is_finite() {
            self.cost[row * self.cols + col] = Some(cost);
        }
    }

    pub fn get(&self, row: usize, col: usize) -> Option<f64> {
        self.cost[row * self.cols + col]
    }
}

/// The `lsap` solver refused a problem (only possible with non-finite costs, which the matrix
/// keeps out).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("assignment solver failed: {0}")]
pub struct AssignError(String);

/// Reusable buffers of the solver.
#[derive(Debug, Default)]
pub struct Assigner {
    parent: Vec<usize>,
    comp_rows: Vec<Vec<usize>>,
    comp_cols: Vec<Vec<usize>>,
    sub: Vec<f64>,
}

fn find(parent: &mut [usize], mut i: usize) -> usize {
    while parent[i] != i {
        parent[i] = parent[parent[i]];
        i = parent[i];
    }
    i
}

impl Assigner {
    /// Solves, appending `(row, col)` matches (each row and column at most once, only feasible
    /// pairs) to `out` in increasing row order.
    pub fn solve(&mut self, m: &CostMatrix, out: &mut Vec<(usize, usize)>) -> Result<(), AssignError> {
        out.clear();
        let (nr, nc) = (m.rows, m.cols);
        if nr == 0 || nc == 0 {
            return Ok(());
        }
        // Union-find over rows (0..nr) and columns (nr..nr+nc) joined by feasible pairs.
        self.parent.clear();
        self.parent.extend(0..nr + nc);
        for r in 0..nr {
            for c in 0..nc {
                if m.get(r, c).is_some() {
                    let a = find(&mut self.parent, r);
                    let b = find(&mut self.parent, nr + c);
                    if a != b {
                        self.parent[a] = b;
                    }
                }
            }
        }
        for v in self.comp_rows.iter_mut().chain(self.comp_cols.iter_mut()) {
            v.clear();
        }
        if self.comp_rows.len() < nr + nc {
            self.comp_rows.resize_with(nr + nc, Vec::new);
            self.comp_cols.resize_with(nr + nc, Vec::new);
        }
        for r in 0..nr {
            let root = find(&mut self.parent, r);
            self.comp_rows[root].push(r);
        }
        for c in 0..nc {
            let root = find(&mut self.parent, nr + c);
            self.comp_cols[root].push(c);
        }
        for root in 0..nr + nc {
            let (rows, cols) = (&self.comp_rows[root], &self.comp_cols[root]);
            if rows.is_empty() || cols.is_empty() {
                continue;
            }
            if rows.len() == 1 && cols.len() == 1 {
                // A component of one row and one column is one feasible pair.
                out.push((rows[0], cols[0]));
                continue;
            }
            // Larger than the sum of any min(rows, cols) feasible costs.
            let mut big = 1.0;
            for &r in rows {
                for &c in cols {
                    if let Some(x) = m.get(r, c) {
                        big += x.abs();
                    }
                }
            }
            big *= 2.0;
            self.sub.clear();
            for &r in rows {
                for &c in cols {
                    self.sub.push(m.get(r, c).unwrap_or(big));
                }
            }
            let (ra, ca) = lsap::solve(rows.len(), cols.len(), &self.sub, false)
                .map_err(|e| AssignError(format!("{e:?}")))?;
            for (i, j) in ra.into_iter().zip(ca) {
                let (r, c) = (rows[i], cols[j]);
                if m.get(r, c).is_some() {
                    out.push((r, c));
                }
            }
        }
        out.sort_unstable();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bx(x: f32, y: f32, w: f32, h: f32) -> PixelBox {
        PixelBox {
            x_min_px: x,
            y_min_px: y,
            x_max_px: x + w,
            y_max_px: y + h,
        }
    }

    #[test]
    fn iou_known_values() {
        let a = bx(0.0, 0.0, 10.0, 10.0);
        assert_eq!(iou(&a, &a), 1.0);
        // Shifted by half a width: 50 / 150.
        assert!((iou(&a, &bx(5.0, 0.0, 10.0, 10.0)) - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(iou(&a, &bx(10.0, 0.0, 10.0, 10.0)), 0.0);
        assert_eq!(iou(&a, &bx(50.0, 50.0, 1.0, 1.0)), 0.0);
        // Contained box: 4 / 100.
        assert!((iou(&a, &bx(1.0, 1.0, 2.0, 2.0)) - 0.04).abs() < 1e-12);
        // Degenerate boxes have no overlap.
        assert_eq!(iou(&bx(0.0, 0.0, 0.0, 0.0), &bx(0.0, 0.0, 0.0, 0.0)), 0.0);
    }

    fn solve(rows: usize, cols: usize, entries: &[(usize, usize, f64)]) -> Vec<(usize, usize)> {
        let mut m = CostMatrix::default();
        m.reset(rows, cols);
        for &(r, c, x) in entries {
            m.set(r, c, x);
        }
        let mut out = Vec::new();
        Assigner::default().solve(&m, &mut out).expect("solves");
        out
    }

    #[test]
    fn global_optimum_beats_greedy() {
        // Greedy would take (0,0) at 0.1 and leave (1,1) at 0.9: 1.0. Optimum: 0.2 + 0.3.
        let got = solve(2, 2, &[(0, 0, 0.1), (0, 1, 0.2), (1, 0, 0.3), (1, 1, 0.9)]);
        assert_eq!(got, vec![(0, 1), (1, 0)]);
    }

    #[test]
    fn gated_pairs_are_never_returned_and_cardinality_is_maximal() {
        // Row 1 can only take column 0; row 0 takes column 1 although column 0 is cheaper.
        let got = solve(2, 2, &[(0, 0, 0.05), (0, 1, 0.6), (1, 0, 0.55)]);
        assert_eq!(got, vec![(0, 1), (1, 0)]);
        assert!(solve(3, 3, &[]).is_empty());
        assert_eq!(solve(2, 3, &[(1, 2, f64::NAN), (0, 0, 0.5)]), vec![(0, 0)]);
    }

    #[test]
    fn rectangular_and_separate_components() {
        let got = solve(
            3,
            5,
            &[(0, 4, 0.3), (1, 0, 0.2), (1, 1, 0.1), (2, 1, 0.05), (2, 0, 0.5)],
        );
        // Component {rows 1,2; cols 0,1}: (1,0)+(2,1) = 0.25 < (1,1)+(2,0) = 0.6.
        assert_eq!(got, vec![(0, 4), (1, 0), (2, 1)]);
        assert_eq!(solve(0, 4, &[]), vec![]);
        assert_eq!(solve(4, 1, &[(0, 0, 0.9), (3, 0, 0.1)]), vec![(3, 0)]);
    }

    #[test]
    fn matches_brute_force_on_random_matrices() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..300 {
            let rows = rng.random_range(1..5);
            let cols = rng.random_range(1..5);
            let mut entries = Vec::new();
            for r in 0..rows {
                for c in 0..cols {
                    if rng.random_bool(0.6) {
                        entries.push((r, c, rng.random_range(0.0..1.0)));
                    }
                }
            }
            let got = solve(rows, cols, &entries);
            let score = |pairs: &[(usize, usize)]| {
                let cost: f64 = pairs
                    .iter()
                    .map(|&(r, c)| entries.iter().find(|e| e.0 == r && e.1 == c).expect("feasible").2)
                    .sum();
                (pairs.len(), cost)
            };
            let (n_got, c_got) = score(&got);
            // Brute force over all partial matchings.
            let mut best = (0usize, 0.0f64);
            let mut stack = vec![(0usize, Vec::<(usize, usize)>::new())];
            while let Some((r, pairs)) = stack.pop() {
                if r == rows {
                    let (n, c) = score(&pairs);
                    if n > best.0 || (n == best.0 && c < best.1) {
                        best = (n, c);
                    }
                    continue;
                }
                stack.push((r + 1, pairs.clone()));
                for e in entries.iter().filter(|e| e.0 == r) {
                    if pairs.iter().all(|p| p.1 != e.1) {
                        let mut p = pairs.clone();
                        p.push((r, e.1));
                        stack.push((r + 1, p));
                    }
                }
            }
            assert_eq!(n_got, best.0, "{entries:?}");
            assert!(
                (c_got - best.1).abs() < 1e-9,
                "{entries:?}: {c_got} vs {}",
                best.1
            );
        }
    }
}
