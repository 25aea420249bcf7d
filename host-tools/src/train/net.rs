//! The trainable tanh MLP (f32): batched forward and backward passes on
//! `matrixmultiply`'s GEMM, and Adam. Layout matches s3f-core's `Dense`:
//! weights row-major `[n_out][n_in]`, then biases.

use s3f_core::rng::Rng;

/// Parameters of a tanh MLP (hidden layers tanh, output linear).
#[derive(Clone, Debug, PartialEq)]
pub struct Net {
    /// Layer widths from the input to the output.
    pub widths: Vec<usize>,
    /// Per layer: weights `[n_out][n_in]` then biases `[n_out]`, flat.
    pub params: Vec<Vec<f32>>,
}

/// What a forward pass keeps for the backward pass.
pub struct Activations {
    /// Rows of the batch.
    pub rows: usize,
    /// `a[0]` is the input; `a[l]` the output of layer `l` (tanh'ed for hidden).
    pub a: Vec<Vec<f32>>,
}

/// A matrix read in place: element (r, c) of its `rows x cols` is
/// `data[r * strides.0 + c * strides.1]`, so a transpose is a swap of the
/// strides.
#[derive(Clone, Copy)]
struct View<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    /// Row and column strides.
    strides: (isize, isize),
}

/// `C (m x n) = A (m x k) B (k x n) + beta C`, C row-major.
fn gemm(a: View<'_>, b: View<'_>, beta: f32, c: &mut [f32]) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    assert_eq!(b.rows, k, "inner dimensions differ");
    let ((rsa, csa), (rsb, csb)) = (a.strides, b.strides);
    let (a, b) = (a.data, b.data);
    // Bounds: every index the kernel touches lies inside the slices, which
    // the asserts establish for the strides this module uses.
    let last = |r: isize, cs: isize, rows: usize, cols: usize| {
        (rows.max(1) - 1) as isize * r + (cols.max(1) - 1) as isize * cs
    };
    assert!(m > 0 && k > 0 && n > 0);
    assert!((last(rsa, csa, m, k) as usize) < a.len());
    assert!((last(rsb, csb, k, n) as usize) < b.len());
    assert!(c.len() >= m * n);
    // SAFETY: the pointers are valid for the extents checked above, and `c`
    // (row-major m x n, exclusive borrow) does not alias `a` or `b`.
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            rsa,
            csa,
            b.as_ptr(),
            rsb,
            csb,
            beta,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

impl Net {
    /// Glorot-uniform weights (the output layer scaled by 0.1 so training
    /// starts near the middle of the control bounds), zero biases.
    pub fn new(widths: &[usize], seed: u64) -> Self {
        let mut rng = Rng::new(seed);
        let params = widths
            .windows(2)
            .enumerate()
            .map(|(l, w)| {
                let (i, o) = (w[0], w[1]);
                let mut lim = (6.0 / (i + o) as f32).sqrt();
                if l + 2 == widths.len() {
                    lim *= 0.1;
                }
                let mut p: Vec<f32> = (0..i * o).map(|_| rng.uniform(-lim, lim)).collect();
                p.extend(std::iter::repeat_n(0.0, o));
                p
            })
            .collect();
        Self {
            widths: widths.to_vec(),
            params,
        }
    }

    /// Number of layers.
    pub fn layers(&self) -> usize {
        self.widths.len() - 1
    }

    /// Batched forward pass over `rows` inputs laid out row-major.
    pub fn forward(&self, x: &[f32], rows: usize) -> Activations {
        let mut a = vec![x.to_vec()];
        let last = self.layers() - 1;
        for l in 0..self.layers() {
            let (i, o) = (self.widths[l], self.widths[l + 1]);
            let (w, b) = self.params[l].split_at(i * o);
            let mut z = Vec::with_capacity(rows * o);
            for _ in 0..rows {
                z.extend_from_slice(b);
            }
            // Z (rows x o) = A (rows x i) W^T (i x o) + Z(bias).
            let x = View {
                data: &a[l],
                rows,
                cols: i,
                strides: (i as isize, 1),
            };
            let wt = View {
                data: w,
                rows: i,
                cols: o,
                strides: (1, i as isize),
            };
            gemm(x, wt, 1.0, &mut z);
            if l != last {
                z.iter_mut().for_each(|v| *v = v.tanh());
            }
            a.push(z);
        }
        Activations { rows, a }
    }

    /// Gradients of the loss w.r.t. the parameters given `dy`, its gradient
    /// w.r.t. the outputs (rows x outputs). Same layout as `params`.
    pub fn backward(&self, act: &Activations, dy: &[f32]) -> Vec<Vec<f32>> {
        let rows = act.rows;
        let mut grads: Vec<Vec<f32>> = self.params.iter().map(|p| vec![0.0; p.len()]).collect();
        let mut dz = dy.to_vec();
        for l in (0..self.layers()).rev() {
            let (i, o) = (self.widths[l], self.widths[l + 1]);
            if l != self.layers() - 1 {
                // Through tanh: dz = da (1 - a^2).
                for (d, a) in dz.iter_mut().zip(&act.a[l + 1]) {
                    *d *= 1.0 - a * a;
                }
            }
            let (gw, gb) = grads[l].split_at_mut(i * o);
            // dW (o x i) = dZ^T (o x rows) A_prev (rows x i).
            let dzt = View {
                data: &dz,
                rows: o,
                cols: rows,
                strides: (1, o as isize),
            };
            let prev = View {
                data: &act.a[l],
                rows,
                cols: i,
                strides: (i as isize, 1),
            };
            gemm(dzt, prev, 0.0, gw);
            for r in 0..rows {
                for (g, d) in gb.iter_mut().zip(&dz[r * o..(r + 1) * o]) {
                    *g += d;
                }
            }
            if l > 0 {
                // dA_prev (rows x i) = dZ (rows x o) W (o x i).
                let mut da = vec![0.0; rows * i];
                let dzv = View {
                    data: &dz,
                    rows,
                    cols: o,
                    strides: (o as isize, 1),
                };
                let w = View {
                    data: &self.params[l][..i * o],
                    rows: o,
                    cols: i,
                    strides: (i as isize, 1),
                };
                gemm(dzv, w, 0.0, &mut da);
                dz = da;
            }
        }
        grads
    }
}

/// Adam (Kingma and Ba) over a [`Net`]'s parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    /// First moments.
    pub m: Vec<Vec<f32>>,
    /// Second moments.
    pub v: Vec<Vec<f32>>,
    /// Steps taken.
    pub t: u64,
}

impl Adam {
    /// Zero moments for `net`.
    pub fn new(net: &Net) -> Self {
        let z: Vec<Vec<f32>> = net.params.iter().map(|p| vec![0.0; p.len()]).collect();
        Self {
            m: z.clone(),
            v: z,
            t: 0,
        }
    }

    /// One step of size `lr` along `grads`, with decoupled weight decay
    /// `wd` (AdamW; 0 for plain Adam).
    pub fn step(&mut self, net: &mut Net, grads: &[Vec<f32>], lr: f32, wd: f32) {
        const B1: f32 = 0.9;
        const B2: f32 = 0.999;
        const EPS: f32 = 1e-8;
        self.t += 1;
        let c1 = 1.0 - B1.powi(self.t as i32);
        let c2 = 1.0 - B2.powi(self.t as i32);
        for (l, g) in grads.iter().enumerate() {
            let (p, m, v) = (&mut net.params[l], &mut self.m[l], &mut self.v[l]);
            for j in 0..g.len() {
                m[j] = B1 * m[j] + (1.0 - B1) * g[j];
                v[j] = B2 * v[j] + (1.0 - B2) * g[j] * g[j];
                p[j] -= lr * ((m[j] / c1) / ((v[j] / c2).sqrt() + EPS) + wd * p[j]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Loss = sum of outputs squared / 2; compare the backward pass with
    /// central finite differences on every parameter of a small net.
    #[test]
    #[allow(clippy::needless_range_loop)] // perturbs params[l][j] in copies
    fn backward_matches_finite_differences() {
        let net = Net::new(&[3, 5, 4, 2], 1);
        let rows = 3;
        let x: Vec<f32> = (0..rows * 3).map(|i| (i as f32 * 0.37).sin()).collect();
        let loss = |n: &Net| -> f64 {
            let a = n.forward(&x, rows);
            a.a.last()
                .unwrap()
                .iter()
                .map(|v| 0.5 * (*v as f64).powi(2))
                .sum()
        };
        let act = net.forward(&x, rows);
        let dy = act.a.last().unwrap().clone();
        let g = net.backward(&act, &dy);
        for l in 0..net.layers() {
            for j in 0..net.params[l].len() {
                let eps = 1e-2f32;
                let mut a = net.clone();
                a.params[l][j] += eps;
                let mut b = net.clone();
                b.params[l][j] -= eps;
                let fd = (loss(&a) - loss(&b)) / (2.0 * eps as f64);
                assert!(
                    (fd - g[l][j] as f64).abs() < 1e-3 + 1e-2 * fd.abs(),
                    "layer {l} param {j}: {fd} vs {}",
                    g[l][j]
                );
            }
        }
    }

    #[test]
    fn adam_fits_a_line() {
        // y = 2x - 1 with a linear net.
        let mut net = Net::new(&[1, 1], 3);
        let mut adam = Adam::new(&net);
        let x: Vec<f32> = (0..16).map(|i| i as f32 / 8.0 - 1.0).collect();
        for _ in 0..2000 {
            let act = net.forward(&x, 16);
            let dy: Vec<f32> = act.a[1]
                .iter()
                .zip(&x)
                .map(|(y, x)| (y - (2.0 * x - 1.0)) / 16.0)
                .collect();
            let g = net.backward(&act, &dy);
            adam.step(&mut net, &g, 0.01, 0.0);
        }
        assert!((net.params[0][0] - 2.0).abs() < 1e-2, "{:?}", net.params);
        assert!((net.params[0][1] + 1.0).abs() < 1e-2, "{:?}", net.params);
    }
}
