//! Multi-layer perceptrons with a hand-written backward pass.
//!
//! One [`Mlp`] holds `groups` independent networks of the same shape as stacked weights
//! `(groups, in, out)`, so TD3's twin critics run as one batched matmul per layer. Weights are
//! stored `(in, out)` — the transpose of PyTorch's `Linear.weight` — so a layer is `x @ W + b`.
//! Nothing here records an autograd graph: [`Mlp::forward`] keeps the activations the backward
//! pass needs and [`Mlp::backward`] applies the chain rule layer by layer.

use candle_core::Tensor;
use rand::Rng;

use crate::error::Result;
use crate::low::tensor::{Kernel, from_vec, read, read2, vectorized, write};

/// What follows the last linear layer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Head {
    /// Nothing (Q networks).
    Identity,
    /// `scale * tanh(z)` (the policy, scaled to the action bound).
    Tanh {
        /// The action bound.
        scale: f32,
    },
}

/// Which of the stacked networks a pass uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Groups {
    /// Every network, batched.
    All,
    /// One network (TD3's policy loss uses the first critic only).
    One(usize),
}

/// Stacked MLPs with ReLU hidden layers.
#[derive(Debug)]
pub(crate) struct Mlp {
    groups: usize,
    /// Layer widths: `[input, hidden..., output]`.
    sizes: Vec<usize>,
    /// Layer `l`: `(groups, sizes[l], sizes[l + 1])`.
    pub(crate) weights: Vec<Tensor>,
    /// Layer `l`: `(groups, sizes[l + 1])`.
    pub(crate) biases: Vec<Tensor>,
    head: Head,
}

/// The activations of one forward pass, kept for [`Mlp::backward`].
pub(crate) struct Trace {
    /// The shared input `(batch, in)`.
    x: Tensor,
    /// Post-ReLU output of each hidden layer, `(gc, batch, width)`.
    hidden: Vec<Tensor>,
    /// `tanh(z)` of a [`Head::Tanh`] network, `(gc, batch, out)`.
    tanh: Option<Tensor>,
    /// The network output `(gc, batch, out)` (scaled for [`Head::Tanh`]).
    pub(crate) out: Tensor,
    batch: usize,
    g0: usize,
    gc: usize,
}

/// Parameter gradients, in layer order.
pub(crate) struct Grads {
    /// Layer `l`: `(gc, in, out)`.
    pub(crate) weights: Vec<Tensor>,
    /// Layer `l`: `gc * out` values.
    pub(crate) biases: Vec<Vec<f32>>,
}

impl Mlp {
    /// PyTorch `nn.Linear` initialisation: weights and biases uniform in ±1/sqrt(fan_in),
    /// drawn network by network, layer by layer, weights (row-major `(in, out)`) before biases.
    pub(crate) fn new(
        groups: usize,
        sizes: &[usize],
        head: Head,
        rng: &mut impl Rng,
    ) -> Result<Self> {
        let layers = sizes.len() - 1;
        let mut w: Vec<Vec<f32>> = (0..layers)
            .map(|l| vec![0.0; groups * sizes[l] * sizes[l + 1]])
            .collect();
        let mut b: Vec<Vec<f32>> = (0..layers)
            .map(|l| vec![0.0; groups * sizes[l + 1]])
            .collect();
        for g in 0..groups {
            for l in 0..layers {
                let (fan_in, fan_out) = (sizes[l], sizes[l + 1]);
                let bound = (1.0 / (fan_in as f64).sqrt()) as f32;
                for v in &mut w[l][g * fan_in * fan_out..(g + 1) * fan_in * fan_out] {
                    *v = rng.random_range(-bound..bound);
                }
                for v in &mut b[l][g * fan_out..(g + 1) * fan_out] {
                    *v = rng.random_range(-bound..bound);
                }
            }
        }
        let weights = w
            .into_iter()
            .enumerate()
            .map(|(l, v)| from_vec(v, &[groups, sizes[l], sizes[l + 1]]))
            .collect::<Result<_>>()?;
        let biases = b
            .into_iter()
            .enumerate()
            .map(|(l, v)| from_vec(v, &[groups, sizes[l + 1]]))
            .collect::<Result<_>>()?;
        Ok(Self {
            groups,
            sizes: sizes.to_vec(),
            weights,
            biases,
            head,
        })
    }

    /// An independent copy (new storage), as `copy.deepcopy` makes TD3's target networks.
    pub(crate) fn deep_copy(&self) -> Result<Self> {
        Ok(Self {
            groups: self.groups,
            sizes: self.sizes.clone(),
            weights: self
                .weights
                .iter()
                .map(Tensor::copy)
                .collect::<candle_core::Result<_>>()?,
            biases: self
                .biases
                .iter()
                .map(Tensor::copy)
                .collect::<candle_core::Result<_>>()?,
            head: self.head,
        })
    }

    /// Number of linear layers.
    pub(crate) fn layers(&self) -> usize {
        self.sizes.len() - 1
    }

    /// Width of the output layer.
    pub(crate) fn out_dim(&self) -> usize {
        self.sizes[self.sizes.len() - 1]
    }

    /// Every parameter tensor with its name: `{prefix}.{layer}.weight` and `.bias`.
    pub(crate) fn named(&self, prefix: &str) -> Vec<(String, &Tensor)> {
        let mut out = Vec::with_capacity(2 * self.layers());
        for l in 0..self.layers() {
            out.push((format!("{prefix}.{l}.weight"), &self.weights[l]));
            out.push((format!("{prefix}.{l}.bias"), &self.biases[l]));
        }
        out
    }

    fn range(&self, groups: Groups) -> (usize, usize) {
        match groups {
            Groups::All => (0, self.groups),
            Groups::One(g) => (g, 1),
        }
    }

    fn weight(&self, l: usize, g0: usize, gc: usize) -> Result<Tensor> {
        if gc == self.groups {
            Ok(self.weights[l].clone())
        } else {
            Ok(self.weights[l].narrow(0, g0, gc)?)
        }
    }

    /// Forward pass of the selected networks on a shared input `x` of shape `(batch, in)`.
    pub(crate) fn forward(&self, x: &Tensor, groups: Groups) -> Result<Trace> {
        let (batch, inp) = x.dims2()?;
        let (g0, gc) = self.range(groups);
        let layers = self.layers();
        let mut hidden: Vec<Tensor> = Vec::with_capacity(layers - 1);
        let mut tanh = None;
        let mut out = None;
        for l in 0..layers {
            let lhs = match hidden.last() {
                None => x.unsqueeze(0)?.broadcast_as((gc, batch, inp))?,
                Some(h) => h.clone(),
            };
            let n = self.sizes[l + 1];
            let z = match hidden.last() {
                // A single output (the Q head) is a dot product per row: gemm's setup costs more
                // than the arithmetic at this size.
                Some(h) if n == 1 => {
                    let k = self.sizes[l];
                    let q = read2(h, &self.weights[l], |h, w| {
                        vectorized(RowDots {
                            h,
                            w: &w[g0 * k..(g0 + gc) * k],
                            batch,
                            k,
                        })
                    })?;
                    from_vec(q, &[gc, batch, 1])?
                }
                _ => lhs.matmul(&self.weight(l, g0, gc)?)?,
            };
            let last = l + 1 == layers;
            let act = if !last {
                Act::Relu
            } else if let Head::Tanh { .. } = self.head {
                Act::Tanh
            } else {
                Act::Identity
            };
            read(&self.biases[l], |bias| {
                let bias = &bias[g0 * n..(g0 + gc) * n];
                write(&z, |z| {
                    vectorized(BiasAct {
                        z,
                        bias,
                        batch,
                        n,
                        act,
                    })
                })
            })??;
            if !last {
                hidden.push(z);
            } else if let Head::Tanh { scale } = self.head {
                let scaled = read(&z, |t| t.iter().map(|&t| scale * t).collect::<Vec<f32>>())?;
                out = Some(from_vec(scaled, &[gc, batch, n])?);
                tanh = Some(z);
            } else {
                out = Some(z);
            }
        }
        let out = out.ok_or_else(|| candle_core::Error::Msg("network without layers".into()))?;
        Ok(Trace {
            x: x.clone(),
            hidden,
            tanh,
            out,
            batch,
            g0,
            gc,
        })
    }

    /// Backward pass from `d_out`, the loss gradient w.r.t. the output `(gc, batch, out)`.
    ///
    /// With `param_grads` it returns the parameter gradients; with `input_cols = Some((start,
    /// len))` it also returns the gradient w.r.t. those input columns, `(gc, batch, len)`.
    pub(crate) fn backward(
        &self,
        trace: &Trace,
        d_out: Vec<f32>,
        param_grads: bool,
        input_cols: Option<(usize, usize)>,
    ) -> Result<(Option<Grads>, Option<Tensor>)> {
        let (batch, g0, gc) = (trace.batch, trace.g0, trace.gc);
        let layers = self.layers();
        let n_out = self.out_dim();
        let mut d_out = d_out;
        if let (Head::Tanh { scale }, Some(t)) = (self.head, &trace.tanh) {
            // out = scale * t, t = tanh(z): dz = (d * scale) * (1 - t^2), PyTorch's order.
            read(t, |t| {
                vectorized(TanhBackward {
                    d: &mut d_out,
                    t,
                    scale,
                })
            })?;
        }
        let mut d = from_vec(d_out, &[gc, batch, n_out])?;
        let mut w_grads = Vec::with_capacity(layers);
        let mut b_grads = Vec::with_capacity(layers);
        let mut d_input = None;
        for l in (0..layers).rev() {
            let n = self.sizes[l + 1];
            if n == 1 && l > 0 {
                // Single-output layer: rank-1 products by hand (see `forward`).
                let k = self.sizes[l];
                let h = &trace.hidden[l - 1];
                let (dw, d_prev) = read2(&d, h, |d, h| {
                    read(&self.weights[l], |w| {
                        let w = &w[g0 * k..(g0 + gc) * k];
                        let dw =
                            param_grads.then(|| vectorized(WeightedRowSums { h, d, batch, k }));
                        (dw, vectorized(OuterReluBackward { d, w, h, batch, k }))
                    })
                })??;
                if let Some(dw) = dw {
                    w_grads.push(from_vec(dw, &[gc, k, 1])?);
                    b_grads.push(read(&d, |d| vectorized(ColumnSums { d, gc, batch, n: 1 }))?);
                }
                d = from_vec(d_prev, &[gc, batch, k])?;
                continue;
            }
            let w = self.weight(l, g0, gc)?;
            if param_grads {
                let lhs_t = if l == 0 {
                    let inp = self.sizes[0];
                    trace
                        .x
                        .unsqueeze(0)?
                        .broadcast_as((gc, batch, inp))?
                        .transpose(1, 2)?
                } else {
                    trace.hidden[l - 1].transpose(1, 2)?
                };
                w_grads.push(lhs_t.matmul(&d)?);
                b_grads.push(read(&d, |d| vectorized(ColumnSums { d, gc, batch, n }))?);
            }
            if l > 0 {
                let d_prev = d.matmul(&w.transpose(1, 2)?)?;
                // ReLU backward on the layer's output: the gradient passes where h > 0.
                read(&trace.hidden[l - 1], |h| {
                    write(&d_prev, |dp| vectorized(ReluBackward { d: dp, h }))
                })??;
                d = d_prev;
            } else if let Some((start, len)) = input_cols {
                d_input = Some(d.matmul(&w.narrow(1, start, len)?.transpose(1, 2)?)?);
            }
        }
        let grads = param_grads.then(|| {
            w_grads.reverse();
            b_grads.reverse();
            Grads {
                weights: w_grads,
                biases: b_grads,
            }
        });
        Ok((grads, d_input))
    }
}

/// The activation applied after a layer's bias.
#[derive(Clone, Copy)]
enum Act {
    Relu,
    Tanh,
    Identity,
}

/// `z[g, r, :] = act(z[g, r, :] + bias[g, :])` for `z` of shape `(gc, batch, n)`.
struct BiasAct<'a> {
    z: &'a mut [f32],
    bias: &'a [f32],
    batch: usize,
    n: usize,
    act: Act,
}

impl Kernel for BiasAct<'_> {
    type Output = ();

    #[inline(always)]
    fn run(self) {
        let Self {
            z,
            bias,
            batch,
            n,
            act,
        } = self;
        for (zg, bg) in z.chunks_exact_mut(batch * n).zip(bias.chunks_exact(n)) {
            for row in zg.chunks_exact_mut(n) {
                match act {
                    Act::Relu => {
                        for (v, &b) in row.iter_mut().zip(bg) {
                            let x = *v + b;
                            *v = if x > 0.0 { x } else { 0.0 };
                        }
                    }
                    Act::Tanh => {
                        for (v, &b) in row.iter_mut().zip(bg) {
                            *v = (*v + b).tanh();
                        }
                    }
                    Act::Identity => {
                        for (v, &b) in row.iter_mut().zip(bg) {
                            *v += b;
                        }
                    }
                }
            }
        }
    }
}

/// `out = scale * t`, `t = tanh(z)`: `dz = (d * scale) * (1 - t^2)`, in PyTorch's order.
struct TanhBackward<'a> {
    d: &'a mut [f32],
    t: &'a [f32],
    scale: f32,
}

impl Kernel for TanhBackward<'_> {
    type Output = ();

    #[inline(always)]
    fn run(self) {
        for (d, &t) in self.d.iter_mut().zip(self.t) {
            *d = (*d * self.scale) * (1.0 - t * t);
        }
    }
}

/// ReLU backward on the layer's output `h`: the gradient passes where `h > 0`.
struct ReluBackward<'a> {
    d: &'a mut [f32],
    h: &'a [f32],
}

impl Kernel for ReluBackward<'_> {
    type Output = ();

    #[inline(always)]
    fn run(self) {
        for (d, &h) in self.d.iter_mut().zip(self.h) {
            *d = if h > 0.0 { *d } else { 0.0 };
        }
    }
}

/// Sums over the batch of `d` `(gc, batch, n)`: the bias gradient, `gc * n` values.
struct ColumnSums<'a> {
    d: &'a [f32],
    gc: usize,
    batch: usize,
    n: usize,
}

impl Kernel for ColumnSums<'_> {
    type Output = Vec<f32>;

    #[inline(always)]
    fn run(self) -> Vec<f32> {
        let Self { d, gc, batch, n } = self;
        let mut sums = vec![0.0_f32; gc * n];
        for (dg, sg) in d.chunks_exact(batch * n).zip(sums.chunks_exact_mut(n)) {
            for row in dg.chunks_exact(n) {
                for (s, &v) in sg.iter_mut().zip(row) {
                    *s += v;
                }
            }
        }
        sums
    }
}

/// `q[g, r] = h[g, r, :] . w[g, :]` for `h` of shape `(gc, batch, k)`: `gc * batch` values.
struct RowDots<'a> {
    h: &'a [f32],
    w: &'a [f32],
    batch: usize,
    k: usize,
}

impl Kernel for RowDots<'_> {
    type Output = Vec<f32>;

    #[inline(always)]
    fn run(self) -> Vec<f32> {
        let Self { h, w, batch, k } = self;
        let mut out = vec![0.0_f32; h.len() / k];
        let mut o = 0;
        for (hg, wg) in h.chunks_exact(batch * k).zip(w.chunks_exact(k)) {
            for row in hg.chunks_exact(k) {
                // Sixteen partial sums, so that the loop vectorises (one running sum cannot).
                let mut acc = [0.0_f32; 16];
                let (rc, rr) = row.as_chunks::<16>();
                let (wc, wr) = wg.as_chunks::<16>();
                for (a, b) in rc.iter().zip(wc) {
                    for i in 0..16 {
                        acc[i] += a[i] * b[i];
                    }
                }
                let mut sum = 0.0;
                for (a, b) in rr.iter().zip(wr) {
                    sum += a * b;
                }
                for a in acc {
                    sum += a;
                }
                out[o] = sum;
                o += 1;
            }
        }
        out
    }
}

/// `dw[g, :] = sum_r d[g, r] * h[g, r, :]`, the weight gradient of a single-output layer.
struct WeightedRowSums<'a> {
    h: &'a [f32],
    d: &'a [f32],
    batch: usize,
    k: usize,
}

impl Kernel for WeightedRowSums<'_> {
    type Output = Vec<f32>;

    #[inline(always)]
    fn run(self) -> Vec<f32> {
        let Self { h, d, batch, k } = self;
        let mut dw = vec![0.0_f32; h.len() / batch];
        for ((hg, dg), wg) in h
            .chunks_exact(batch * k)
            .zip(d.chunks_exact(batch))
            .zip(dw.chunks_exact_mut(k))
        {
            for (row, &dr) in hg.chunks_exact(k).zip(dg) {
                for (acc, &x) in wg.iter_mut().zip(row) {
                    *acc += dr * x;
                }
            }
        }
        dw
    }
}

/// `d_prev[g, r, :] = d[g, r] * w[g, :]` where `h[g, r, :] > 0`, else 0: the input gradient
/// of a single-output layer through the ReLU before it.
struct OuterReluBackward<'a> {
    d: &'a [f32],
    w: &'a [f32],
    h: &'a [f32],
    batch: usize,
    k: usize,
}

impl Kernel for OuterReluBackward<'_> {
    type Output = Vec<f32>;

    #[inline(always)]
    fn run(self) -> Vec<f32> {
        let Self { d, w, h, batch, k } = self;
        let mut out = vec![0.0_f32; h.len()];
        for (((og, hg), dg), wg) in out
            .chunks_exact_mut(batch * k)
            .zip(h.chunks_exact(batch * k))
            .zip(d.chunks_exact(batch))
            .zip(w.chunks_exact(k))
        {
            for ((orow, hrow), &dr) in og.chunks_exact_mut(k).zip(hg.chunks_exact(k)).zip(dg) {
                for ((o, &h), &w) in orow.iter_mut().zip(hrow).zip(wg) {
                    *o = if h > 0.0 { dr * w } else { 0.0 };
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::low::tensor::to_vec;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// `sum(c * out)` for the selected groups.
    fn loss(net: &Mlp, x: &Tensor, groups: Groups, c: &[f32]) -> f64 {
        let out = to_vec(&net.forward(x, groups).expect("forward").out).expect("out");
        out.iter()
            .zip(c)
            .map(|(&o, &c)| f64::from(o) * f64::from(c))
            .sum()
    }

    /// Compares the analytic gradients with central differences, for every parameter and the
    /// requested input columns.
    fn check(net: &Mlp, groups: Groups, input_cols: (usize, usize), rng: &mut ChaCha8Rng) {
        let (batch, inp) = (3, net.sizes[0]);
        let xs: Vec<f32> = (0..batch * inp)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let x = from_vec(xs.clone(), &[batch, inp]).expect("x");
        let gc = if groups == Groups::All { net.groups } else { 1 };
        let c: Vec<f32> = (0..gc * batch * net.out_dim())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let trace = net.forward(&x, groups).expect("forward");
        let (grads, dx) = net
            .backward(&trace, c.clone(), true, Some(input_cols))
            .expect("backward");
        let grads = grads.expect("grads");
        // Small enough that no ReLU input crosses zero (1e-2 did, for this seed), large enough
        // that f32 rounding of the loss stays far below the tolerance.
        let eps = 1e-3_f32;
        let close = |analytic: f32, numeric: f64, what: &str| {
            let err = (f64::from(analytic) - numeric).abs();
            assert!(
                err <= 2e-3 * (1.0 + numeric.abs()),
                "{what}: analytic {analytic} vs numeric {numeric}"
            );
        };
        let (g0, _) = net.range(groups);
        for l in 0..net.layers() {
            let per_group = net.sizes[l] * net.sizes[l + 1];
            let analytic = to_vec(&grads.weights[l]).expect("dw");
            for (i, &a) in analytic.iter().enumerate() {
                let idx = g0 * per_group + i;
                let nudge =
                    |delta: f32| write(&net.weights[l], |w| w[idx] += delta).expect("nudge");
                nudge(eps);
                let up = loss(net, &x, groups, &c);
                nudge(-2.0 * eps);
                let down = loss(net, &x, groups, &c);
                nudge(eps);
                close(
                    a,
                    (up - down) / (2.0 * f64::from(eps)),
                    &format!("layer {l} weight {i}"),
                );
            }
            let n = net.sizes[l + 1];
            for (i, &a) in grads.biases[l].iter().enumerate() {
                let idx = g0 * n + i;
                let nudge = |delta: f32| write(&net.biases[l], |b| b[idx] += delta).expect("nudge");
                nudge(eps);
                let up = loss(net, &x, groups, &c);
                nudge(-2.0 * eps);
                let down = loss(net, &x, groups, &c);
                nudge(eps);
                close(
                    a,
                    (up - down) / (2.0 * f64::from(eps)),
                    &format!("layer {l} bias {i}"),
                );
            }
        }
        let (start, len) = input_cols;
        let dx = to_vec(&dx.expect("dx")).expect("dx");
        for r in 0..batch {
            for j in 0..len {
                let at = |delta: f32| {
                    let mut xs = xs.clone();
                    xs[r * inp + start + j] += delta;
                    loss(net, &from_vec(xs, &[batch, inp]).expect("x"), groups, &c)
                };
                let numeric = (at(eps) - at(-eps)) / (2.0 * f64::from(eps));
                // dx is (gc, batch, len): summed over groups, it is the gradient of the loss.
                let analytic: f32 = (0..gc).map(|g| dx[(g * batch + r) * len + j]).sum();
                close(analytic, numeric, &format!("input {r},{j}"));
            }
        }
    }

    #[test]
    fn backward_matches_central_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        // Twin Q-style nets with a single output (the hand-written rank-1 path) and the policy
        // style with a scaled tanh head (the gemm path for every layer).
        let twin = Mlp::new(2, &[5, 7, 6, 1], Head::Identity, &mut rng).expect("twin");
        check(&twin, Groups::All, (2, 3), &mut rng);
        check(&twin, Groups::One(0), (0, 5), &mut rng);
        check(&twin, Groups::One(1), (3, 2), &mut rng);
        let policy = Mlp::new(1, &[4, 6, 3], Head::Tanh { scale: 0.7 }, &mut rng).expect("policy");
        check(&policy, Groups::All, (0, 4), &mut rng);
    }

    #[test]
    fn one_group_equals_its_slice_of_all_groups() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let twin = Mlp::new(2, &[5, 8, 8, 1], Head::Identity, &mut rng).expect("twin");
        let xs: Vec<f32> = (0..20).map(|_| rng.random_range(-1.0..1.0)).collect();
        let x = from_vec(xs, &[4, 5]).expect("x");
        let all = to_vec(&twin.forward(&x, Groups::All).expect("all").out).expect("all");
        for g in 0..2 {
            let one = to_vec(&twin.forward(&x, Groups::One(g)).expect("one").out).expect("one");
            assert_eq!(one, all[g * 4..(g + 1) * 4]);
        }
    }
}
