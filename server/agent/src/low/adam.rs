//! Adam, as PyTorch's `torch.optim.Adam` computes it (single-tensor path, weight_decay 0).

use crate::error::Result;
use crate::low::mlp::{Grads, Mlp};
use crate::low::tensor::{Kernel, read, vectorized, write};

/// Adam state for every parameter of one [`Mlp`]: first and second moments and the step count.
#[derive(Debug, Clone)]
pub(crate) struct Adam {
    lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    /// Steps taken (PyTorch's `state["step"]`, shared by all parameters of the optimiser).
    pub(crate) step: u64,
    /// Per parameter in [`Mlp::named`] order: `exp_avg`.
    pub(crate) m: Vec<Vec<f32>>,
    /// Per parameter in [`Mlp::named`] order: `exp_avg_sq`.
    pub(crate) v: Vec<Vec<f32>>,
}

/// The per-step constants, rounded to f32 where PyTorch's kernels round them.
struct Consts {
    one_minus_beta1: f32,
    beta2: f32,
    one_minus_beta2: f32,
    bias_correction2_sqrt: f32,
    eps: f32,
    neg_step_size: f32,
}

impl Adam {
    pub(crate) fn new(lr: f64, beta1: f64, beta2: f64, eps: f64, net: &Mlp) -> Result<Self> {
        let sizes = net
            .named("")
            .iter()
            .map(|(_, t)| t.elem_count())
            .collect::<Vec<_>>();
        Ok(Self {
            lr,
            beta1,
            beta2,
            eps,
            step: 0,
            m: sizes.iter().map(|&n| vec![0.0; n]).collect(),
            v: sizes.iter().map(|&n| vec![0.0; n]).collect(),
        })
    }

    /// One Adam step of every parameter of `net` with `grads`.
    pub(crate) fn step(&mut self, net: &Mlp, grads: &Grads) -> Result<()> {
        self.step += 1;
        // Python-float arithmetic in PyTorch: f64, rounded to f32 when handed to the kernels.
        let t = self.step as i32;
        let bias_correction1 = 1.0 - self.beta1.powi(t);
        let bias_correction2 = 1.0 - self.beta2.powi(t);
        let c = Consts {
            one_minus_beta1: (1.0 - self.beta1) as f32,
            beta2: self.beta2 as f32,
            one_minus_beta2: (1.0 - self.beta2) as f32,
            bias_correction2_sqrt: bias_correction2.sqrt() as f32,
            eps: self.eps as f32,
            neg_step_size: (-(self.lr / bias_correction1)) as f32,
        };
        for l in 0..net.layers() {
            let (mw, mb) = self.m.split_at_mut(2 * l + 1);
            let (vw, vb) = self.v.split_at_mut(2 * l + 1);
            let (mw, vw) = (&mut mw[2 * l], &mut vw[2 * l]);
            let (mb, vb) = (&mut mb[0], &mut vb[0]);
            read(&grads.weights[l], |g| {
                write(&net.weights[l], |p| {
                    vectorized(Step {
                        p,
                        g,
                        m: mw,
                        v: vw,
                        c: &c,
                    })
                })
            })??;
            let g = &grads.biases[l];
            write(&net.biases[l], |p| {
                vectorized(Step {
                    p,
                    g,
                    m: mb,
                    v: vb,
                    c: &c,
                })
            })?;
        }
        Ok(())
    }
}

/// `exp_avg.lerp_(g, 1 - b1); exp_avg_sq.mul_(b2).addcmul_(g, g, 1 - b2);
/// denom = exp_avg_sq.sqrt() / sqrt(bc2) + eps; p.addcdiv_(exp_avg, denom, -lr / bc1)`.
struct Step<'a> {
    p: &'a mut [f32],
    g: &'a [f32],
    m: &'a mut [f32],
    v: &'a mut [f32],
    c: &'a Consts,
}

impl Kernel for Step<'_> {
    type Output = ();

    #[inline(always)]
    fn run(self) {
        let c = self.c;
        for (((p, &g), m), v) in self
            .p
            .iter_mut()
            .zip(self.g)
            .zip(self.m.iter_mut())
            .zip(self.v.iter_mut())
        {
            *m += c.one_minus_beta1 * (g - *m);
            *v = *v * c.beta2 + (c.one_minus_beta2 * g) * g;
            let denom = v.sqrt() / c.bias_correction2_sqrt + c.eps;
            *p += (c.neg_step_size * *m) / denom;
        }
    }
}
