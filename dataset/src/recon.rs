//! Recovering OLAT images from pattern frames without a neural network:
//! per-pixel least squares with one normal matrix shared by every pixel,
//! a smoothness prior over neighbouring light directions, and the frame
//! selection of a temporally local solve. Pure math, no I/O.
//!
//! A pattern frame `f` lights `lit_f = {(j, level)}`; each pixel's value is
//! `y_f = sum_j level_j x_j` over its unknown OLAT values `x_j`. All pixels
//! share the frames' lights, so `A^T A` (`lights x lights`) is built once
//! and the pixels are right-hand sides: `(A^T A + ridge I + lambda L^T L)
//! X = A^T Y`, solved by one Cholesky factorisation in f64.

use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum ReconError {
    #[error("frame lights light {index}, but there are {lights} unknowns")]
    LightIndex { index: usize, lights: usize },
    #[error("frame holds {got} pixel values, the fit has {pixels}")]
    Pixels { got: usize, pixels: usize },
    #[error("{field} = {value} is not allowed (allowed: {allowed})")]
    Parameter {
        field: &'static str,
        value: f64,
        allowed: &'static str,
    },
    #[error("normal equations not positive definite at row {row} (pivot {pivot})")]
    NotPositiveDefinite { row: usize, pivot: f64 },
    #[error("light graph: {lights} lights, {neighbours} neighbours each needs more lights")]
    GraphSize { lights: usize, neighbours: usize },
    #[error("prior is over {prior} lights, the fit over {lights}")]
    PriorSize { prior: usize, lights: usize },
}

/// The normal equations `A^T A` and `A^T Y` of a set of frames.
#[derive(Debug, Clone, PartialEq)]
pub struct NormalEquations {
    lights: usize,
    pixels: usize,
    /// `A^T A`, row-major `lights x lights`.
    ata: Vec<f64>,
    /// `A^T Y`, row-major `lights x pixels`.
    aty: Vec<f64>,
    frames: usize,
}

impl NormalEquations {
    pub fn new(lights: usize, pixels: usize) -> Self {
        Self {
            lights,
            pixels,
            ata: vec![0.0; lights * lights],
            aty: vec![0.0; lights * pixels],
            frames: 0,
        }
    }

    pub fn lights(&self) -> usize {
        self.lights
    }

    pub fn pixels(&self) -> usize {
        self.pixels
    }

    /// Frames added so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Adds one frame: `lit` its `(light index, level)`, `y` its value at
    /// every pixel. Checked before anything is added.
    pub fn add_frame(&mut self, lit: &[(usize, f64)], y: &[f64]) -> Result<(), ReconError> {
        if y.len() != self.pixels {
            return Err(ReconError::Pixels {
                got: y.len(),
                pixels: self.pixels,
            });
        }
        if let Some(&(index, _)) = lit.iter().find(|(i, _)| *i >= self.lights) {
            return Err(ReconError::LightIndex {
                index,
                lights: self.lights,
            });
        }
        let n = self.lights;
        for &(i, li) in lit {
            for &(j, lj) in lit {
                self.ata[i * n + j] += li * lj;
            }
            let row = &mut self.aty[i * self.pixels..(i + 1) * self.pixels];
            for (r, v) in row.iter_mut().zip(y) {
                *r += li * v;
            }
        }
        self.frames += 1;
        Ok(())
    }

    /// Mean of `diag(A^T A)`: the scale the ridge and the prior are given in.
    pub fn mean_diagonal(&self) -> f64 {
        let n = self.lights;
        (0..n).map(|i| self.ata[i * n + i]).sum::<f64>() / n.max(1) as f64
    }

    /// Solves `(A^T A + r I + l P) X = A^T Y` and returns `X` (`lights x
    /// pixels`, row-major). `ridge` and the prior's weight are relative:
    /// `r = ridge x mean diag(A^T A)` (1 when no frame lit anything, which
    /// gives `X = 0`), `l = weight x mean diag(A^T A) / mean diag(P)`.
    pub fn solve(&self, ridge: f64, prior: Option<(&Prior, f64)>) -> Result<Vec<f64>, ReconError> {
        check_weight("ridge", ridge)?;
        let n = self.lights;
        let scale = self.mean_diagonal();
        let mut a = self.ata.clone();
        let r = if scale > 0.0 { ridge * scale } else { 1.0 };
        for i in 0..n {
            a[i * n + i] += r;
        }
        if let Some((p, weight)) = prior {
            check_weight("prior weight", weight)?;
            if p.lights != n {
                return Err(ReconError::PriorSize {
                    prior: p.lights,
                    lights: n,
                });
            }
            let l = if p.mean_diagonal > 0.0 {
                weight * scale / p.mean_diagonal
            } else {
                0.0
            };
            if l > 0.0 {
                a.iter_mut().zip(&p.gram).for_each(|(v, g)| *v += l * g);
            }
        }
        let mut x = self.aty.clone();
        cholesky_in_place(&mut a, n)?;
        substitute(&a, n, &mut x, self.pixels);
        Ok(x)
    }
}

fn check_weight(field: &'static str, value: f64) -> Result<(), ReconError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(ReconError::Parameter {
            field,
            value,
            allowed: "a finite number >= 0",
        })
    }
}

/// Cholesky `A = L L^T` of a symmetric `n x n` matrix, `L` in the lower
/// triangle in place.
fn cholesky_in_place(a: &mut [f64], n: usize) -> Result<(), ReconError> {
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        if d <= 0.0 || !d.is_finite() {
            return Err(ReconError::NotPositiveDefinite { row: j, pivot: d });
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in j + 1..n {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = s / d;
        }
    }
    Ok(())
}

/// `L L^T X = B` for `p` right-hand sides, `x` (`n x p`) holding `B` on
/// entry. Row operations over all pixels at once, so the inner loop is a
/// contiguous axpy.
fn substitute(l: &[f64], n: usize, x: &mut [f64], p: usize) {
    for i in 0..n {
        for k in 0..i {
            let lik = l[i * n + k];
            if lik != 0.0 {
                let (done, rest) = x.split_at_mut(i * p);
                for (xi, xk) in rest[..p].iter_mut().zip(&done[k * p..(k + 1) * p]) {
                    *xi -= lik * xk;
                }
            }
        }
        let d = l[i * n + i];
        x[i * p..(i + 1) * p].iter_mut().for_each(|v| *v /= d);
    }
    for i in (0..n).rev() {
        for k in i + 1..n {
            let lki = l[k * n + i];
            if lki != 0.0 {
                let (head, tail) = x.split_at_mut(k * p);
                for (xi, xk) in head[i * p..(i + 1) * p].iter_mut().zip(&tail[..p]) {
                    *xi -= lki * xk;
                }
            }
        }
        let d = l[i * n + i];
        x[i * p..(i + 1) * p].iter_mut().for_each(|v| *v /= d);
    }
}

/// The graph of neighbouring lights: each light joined to its `k` nearest
/// in direction (largest dot product; ties to the lower index), made
/// symmetric (an edge if either end chose the other).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LightGraph {
    neighbours: Vec<Vec<usize>>,
}

impl LightGraph {
    /// `dirs` need not be unit; a zero direction is neighbour to nobody
    /// in particular (its dot products are all 0).
    pub fn nearest(dirs: &[[f64; 3]], k: usize) -> Result<Self, ReconError> {
        let n = dirs.len();
        if k == 0 || k >= n {
            return Err(ReconError::GraphSize {
                lights: n,
                neighbours: k,
            });
        }
        let unit: Vec<[f64; 3]> = dirs
            .iter()
            .map(|d| {
                let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                if len > 0.0 && len.is_finite() {
                    d.map(|v| v / len)
                } else {
                    [0.0; 3]
                }
            })
            .collect();
        let mut neighbours = vec![Vec::new(); n];
        for i in 0..n {
            let mut by_dot: Vec<(f64, usize)> = (0..n)
                .filter(|&j| j != i)
                .map(|j| ((0..3).map(|c| unit[i][c] * unit[j][c]).sum::<f64>(), j))
                .collect();
            by_dot.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
            for &(_, j) in by_dot.iter().take(k) {
                neighbours[i].push(j);
                neighbours[j].push(i);
            }
        }
        for list in &mut neighbours {
            list.sort_unstable();
            list.dedup();
        }
        Ok(Self { neighbours })
    }

    pub fn lights(&self) -> usize {
        self.neighbours.len()
    }

    pub fn neighbours(&self, light: usize) -> &[usize] {
        self.neighbours.get(light).map_or(&[], Vec::as_slice)
    }

    /// `L x` for the graph Laplacian `L = D - W` (unit edge weights):
    /// each light's value times its degree minus its neighbours' values.
    pub fn laplacian_times(&self, x: &[f64]) -> Vec<f64> {
        self.neighbours
            .iter()
            .enumerate()
            .map(|(i, nb)| {
                let xi = x.get(i).copied().unwrap_or(0.0);
                nb.len() as f64 * xi
                    - nb.iter()
                        .map(|&j| x.get(j).copied().unwrap_or(0.0))
                        .sum::<f64>()
            })
            .collect()
    }

    /// The prior `L^T L` (`= L^2`, `L` being symmetric), dense.
    pub fn prior(&self) -> Prior {
        let n = self.lights();
        // Row i of L, sparse: (column, value).
        let row = |i: usize| {
            std::iter::once((i, self.neighbours[i].len() as f64))
                .chain(self.neighbours[i].iter().map(|&j| (j, -1.0)))
        };
        let mut gram = vec![0.0; n * n];
        for i in 0..n {
            for (k, lik) in row(i) {
                for (j, lkj) in row(k) {
                    gram[i * n + j] += lik * lkj;
                }
            }
        }
        let mean_diagonal = (0..n).map(|i| gram[i * n + i]).sum::<f64>() / n.max(1) as f64;
        Prior {
            lights: n,
            gram,
            mean_diagonal,
        }
    }
}

/// A quadratic prior `x^T P x` over the lights, added to the normal matrix.
#[derive(Debug, Clone, PartialEq)]
pub struct Prior {
    lights: usize,
    gram: Vec<f64>,
    mean_diagonal: f64,
}

impl Prior {
    pub fn lights(&self) -> usize {
        self.lights
    }
}

/// Indexes of the frames a temporally local solve at `centre_ns` uses:
/// those with `|t - centre| <= window / 2` (exactly, in integers).
pub fn frames_in_window(times_ns: &[u64], centre_ns: u64, window_ns: u64) -> Vec<usize> {
    times_ns
        .iter()
        .enumerate()
        .filter(|&(_, &t)| 2 * u128::from(t.abs_diff(centre_ns)) <= u128::from(window_ns))
        .map(|(i, _)| i)
        .collect()
}

/// The weight of `grid` whose validation error is least (the first of
/// equals; a NaN error never wins), with that error; `None` for an empty
/// grid or when every error is NaN. The caller's closure sees only the
/// weight, so whatever it compares against is all the choice can depend
/// on: give it the validation data and nothing else.
pub fn select_weight<E>(
    grid: &[f64],
    mut validation_error: impl FnMut(f64) -> Result<f64, E>,
) -> Result<Option<(f64, f64)>, E> {
    let mut best: Option<(f64, f64)> = None;
    for &w in grid {
        let e = validation_error(w)?;
        if e.is_nan() {
            continue;
        }
        if best.is_none_or(|(_, b)| e < b) {
            best = Some((w, e));
        }
    }
    Ok(best)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Directions on a Fibonacci sphere: an even spread like a dome's.
    fn sphere(n: usize) -> Vec<[f64; 3]> {
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        (0..n)
            .map(|i| {
                let y = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
                let r = (1.0 - y * y).sqrt();
                let a = golden * i as f64;
                [r * a.cos(), y, r * a.sin()]
            })
            .collect()
    }

    /// `lights x pixels` values of deterministic content.
    fn images(lights: usize, pixels: usize) -> Vec<f64> {
        (0..lights * pixels)
            .map(|i| ((i * 37 + 11) % 101) as f64 / 101.0 + 0.05)
            .collect()
    }

    fn frame_values(x: &[f64], pixels: usize, lit: &[(usize, f64)]) -> Vec<f64> {
        (0..pixels)
            .map(|p| lit.iter().map(|&(j, l)| l * x[j * pixels + p]).sum())
            .collect()
    }

    fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
        a.iter()
            .zip(b)
            .map(|(u, v)| (u - v).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn a_full_olat_cycle_recovers_every_image_exactly() {
        let (n, p) = (12, 7);
        let x = images(n, p);
        let mut ne = NormalEquations::new(n, p);
        for j in 0..n {
            let lit = [(j, 1.0)];
            ne.add_frame(&lit, &frame_values(&x, p, &lit)).unwrap();
        }
        let got = ne.solve(0.0, None).unwrap();
        assert!(max_abs_diff(&got, &x) < 1e-12, "{}", max_abs_diff(&got, &x));
        // A ridge biases by about its own size, no more.
        let ridged = ne.solve(1e-4, None).unwrap();
        let d = max_abs_diff(&ridged, &x);
        assert!(d > 1e-7 && d < 2e-4, "{d}");
    }

    #[test]
    fn the_prior_vanishes_as_its_weight_goes_to_zero_when_a_has_full_rank() {
        let (n, p) = (10, 5);
        let x = images(n, p);
        let graph = LightGraph::nearest(&sphere(n), 3).unwrap();
        let prior = graph.prior();
        let mut ne = NormalEquations::new(n, p);
        // Pairs of lights at unequal levels: full rank, nothing is OLAT.
        for j in 0..n {
            let lit = [(j, 1.0), ((j + 1) % n, 0.5)];
            ne.add_frame(&lit, &frame_values(&x, p, &lit)).unwrap();
        }
        let plain = ne.solve(0.0, None).unwrap();
        assert!(max_abs_diff(&plain, &x) < 1e-10);
        let tiny = ne.solve(0.0, Some((&prior, 1e-12))).unwrap();
        assert!(max_abs_diff(&tiny, &plain) < 1e-9);
        // A real weight moves the answer: the test can fail.
        let strong = ne.solve(0.0, Some((&prior, 1.0))).unwrap();
        assert!(max_abs_diff(&strong, &plain) > 1e-3);
        // Weight 0 is exactly the plain solve.
        assert_eq!(ne.solve(0.0, Some((&prior, 0.0))).unwrap(), plain);
    }

    #[test]
    fn the_laplacian_of_a_constant_is_zero_and_of_a_spike_is_not() {
        let graph = LightGraph::nearest(&sphere(40), 6).unwrap();
        let lx = graph.laplacian_times(&[2.5; 40]);
        assert!(lx.iter().all(|v| v.abs() < 1e-12), "{lx:?}");
        let mut spike = vec![0.0; 40];
        spike[7] = 1.0;
        let ls = graph.laplacian_times(&spike);
        assert_eq!(ls[7], graph.neighbours(7).len() as f64);
        assert!(graph.neighbours(7).iter().all(|&j| ls[j] == -1.0));
        // Symmetric, at least k neighbours each, never itself.
        for i in 0..40 {
            assert!(graph.neighbours(i).len() >= 6);
            assert!(!graph.neighbours(i).contains(&i));
            for &j in graph.neighbours(i) {
                assert!(graph.neighbours(j).contains(&i));
            }
        }
        // The prior is L^T L: x^T P x = |L x|^2.
        let prior = graph.prior();
        let x: Vec<f64> = (0..40).map(|i| (i as f64 * 0.7).sin()).collect();
        let lx = graph.laplacian_times(&x);
        let quad: f64 = (0..40)
            .map(|i| {
                (0..40)
                    .map(|j| x[i] * prior.gram[i * 40 + j] * x[j])
                    .sum::<f64>()
            })
            .sum();
        let norm: f64 = lx.iter().map(|v| v * v).sum();
        assert!((quad - norm).abs() < 1e-9 * norm, "{quad} vs {norm}");
    }

    #[test]
    fn the_prior_fills_an_unseen_light_from_its_neighbours() {
        let n = 30;
        let graph = LightGraph::nearest(&sphere(n), 5).unwrap();
        let prior = graph.prior();
        // A smooth field over the sphere, one pixel.
        let dirs = sphere(n);
        let x: Vec<f64> = dirs.iter().map(|d| 1.0 + 0.3 * d[1]).collect();
        let mut ne = NormalEquations::new(n, 1);
        for j in (0..n).filter(|&j| j != 4) {
            ne.add_frame(&[(j, 1.0)], &[x[j]]).unwrap();
        }
        let ridge_only = ne.solve(1e-4, None).unwrap();
        assert!(ridge_only[4].abs() < 1e-12, "unseen light is black");
        let smooth = ne.solve(1e-4, Some((&prior, 0.1))).unwrap();
        assert!(
            (smooth[4] - x[4]).abs() < 0.1 * x[4],
            "{} vs {}",
            smooth[4],
            x[4]
        );
    }

    #[test]
    fn bad_input_is_refused_with_the_field() {
        let mut ne = NormalEquations::new(3, 2);
        assert_eq!(
            ne.add_frame(&[(3, 1.0)], &[0.0, 0.0]),
            Err(ReconError::LightIndex {
                index: 3,
                lights: 3
            })
        );
        assert_eq!(
            ne.add_frame(&[(0, 1.0)], &[0.0]),
            Err(ReconError::Pixels { got: 1, pixels: 2 })
        );
        assert_eq!(ne.frames(), 0);
        assert!(matches!(
            ne.solve(f64::NAN, None),
            Err(ReconError::Parameter { field: "ridge", .. })
        ));
        // No frames: the ridge alone, X = 0, not a failure.
        assert_eq!(ne.solve(0.0, None).unwrap(), vec![0.0; 6]);
        let prior = LightGraph::nearest(&sphere(4), 2).unwrap().prior();
        assert!(matches!(
            ne.solve(0.0, Some((&prior, 1.0))),
            Err(ReconError::PriorSize {
                prior: 4,
                lights: 3
            })
        ));
        assert!(matches!(
            ne.solve(
                0.0,
                Some((&LightGraph::nearest(&sphere(3), 1).unwrap().prior(), -1.0))
            ),
            Err(ReconError::Parameter {
                field: "prior weight",
                ..
            })
        ));
        assert!(LightGraph::nearest(&sphere(3), 3).is_err());
        assert!(LightGraph::nearest(&sphere(3), 0).is_err());
    }

    #[test]
    fn a_window_keeps_the_frames_within_half_its_length() {
        let times: Vec<u64> = (0..10).map(|i| i * 100).collect();
        assert_eq!(frames_in_window(&times, 450, 200), [4, 5]);
        // The edges are inside: |t - c| = w / 2 counts.
        assert_eq!(frames_in_window(&times, 400, 200), [3, 4, 5]);
        assert_eq!(frames_in_window(&times, 0, 0), [0]);
        assert!(frames_in_window(&times, 5000, 100).is_empty());
        assert_eq!(frames_in_window(&times, 0, u64::MAX).len(), 10);
    }

    #[test]
    fn the_least_validation_error_wins_and_nan_never_does() {
        let errors = [0.5, 0.2, f64::NAN, 0.2, 0.9];
        let grid = [0.0, 1.0, 2.0, 3.0, 4.0];
        let got = select_weight::<()>(&grid, |w| Ok(errors[w as usize])).unwrap();
        assert_eq!(got, Some((1.0, 0.2)));
        assert_eq!(select_weight::<()>(&[], |_| Ok(0.0)).unwrap(), None);
        assert_eq!(select_weight::<()>(&[1.0], |_| Ok(f64::NAN)).unwrap(), None);
        assert_eq!(select_weight(&[1.0], |_| Err("boom")), Err("boom"));
    }
}
