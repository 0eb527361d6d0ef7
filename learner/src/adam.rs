//! Adam (Kingma & Ba) with state we own, so a checkpoint can save and restore it (tch's optimizer exposes
//! none). Also global-norm gradient clipping and the soft target update.

use tch::{Tensor, nn};

/// Adam over one variable store, with an optional learning-rate scale for the variables of a name prefix
/// (a lower learning rate for the recurrent core, as RESeL does).
#[derive(Debug)]
pub struct Adam {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Updates taken (for bias correction).
    pub step: u64,
    /// Variables sorted by name: a fixed order for the state and for checkpoints.
    params: Vec<(String, Tensor)>,
    lr_scale: Vec<f64>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
}

impl Adam {
    /// Adam with PyTorch's defaults (`beta = (0.9, 0.999)`, `eps = 1e-8`). Variables whose name starts
    /// with `scaled_prefix` get `lr * scale`.
    pub fn new(vs: &nn::VarStore, lr: f64, scaled_prefix: Option<(&str, f64)>) -> Self {
        let mut params: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
        params.sort_by(|a, b| a.0.cmp(&b.0));
        let lr_scale = params
            .iter()
            .map(|(name, _)| match scaled_prefix {
                Some((prefix, scale)) if name.starts_with(prefix) => scale,
                _ => 1.0,
            })
            .collect();
        let m = params.iter().map(|(_, p)| p.zeros_like()).collect();
        let v = params.iter().map(|(_, p)| p.zeros_like()).collect();
        Adam { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8, step: 0, params, lr_scale, m, v }
    }

    pub fn zero_grad(&mut self) {
        for (_, p) in &mut self.params {
            p.zero_grad();
        }
    }

    /// Scales the gradients so their global L2 norm is at most `max_norm`; returns the norm before.
    pub fn clip_grad_norm(&mut self, max_norm: f64) -> f64 {
        let grads: Vec<Tensor> = self.params.iter().map(|(_, p)| p.grad()).filter(Tensor::defined).collect();
        if grads.is_empty() {
            return 0.0;
        }
        let total = tch::no_grad(|| {
            let sq: Vec<Tensor> = grads.iter().map(|g| g.square().sum(g.kind())).collect();
            Tensor::stack(&sq, 0).sum(tch::Kind::Float).sqrt().double_value(&[])
        });
        if max_norm > 0.0 && total > max_norm {
            let scale = max_norm / (total + 1e-6);
            tch::no_grad(|| {
                for mut g in grads {
                    let _ = g.g_mul_scalar_(scale);
                }
            });
        }
        total
    }

    /// One Adam update of every variable that has a gradient.
    pub fn step(&mut self) {
        self.step += 1;
        let t = self.step as i32;
        let bc1 = 1.0 - self.beta1.powi(t);
        let bc2 = 1.0 - self.beta2.powi(t);
        tch::no_grad(|| {
            for (i, (_, p)) in self.params.iter_mut().enumerate() {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let _ = self.m[i].lerp_(&g, 1.0 - self.beta1);
                let _ = self.v[i].lerp_(&g.square(), 1.0 - self.beta2);
                let denom = (&self.v[i] / bc2).sqrt().g_add_scalar(self.eps);
                let update = (&self.m[i] / denom) * (self.lr * self.lr_scale[i] / bc1);
                let _ = p.g_sub_(&update);
            }
        });
    }

    /// The moment estimates as named tensors (`m.<var>`, `v.<var>`), for checkpoints.
    pub fn state(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        for (i, (name, _)) in self.params.iter().enumerate() {
            out.push((format!("m.{name}"), self.m[i].shallow_clone()));
            out.push((format!("v.{name}"), self.v[i].shallow_clone()));
        }
        out
    }

    /// Restores the moments saved by [`Adam::state`]; every variable must be present with its shape.
    pub fn load_state(&mut self, step: u64, tensors: &[(String, Tensor)]) -> Result<(), String> {
        let find = |key: &str| tensors.iter().find(|(n, _)| n == key).map(|(_, t)| t);
        for (i, (name, p)) in self.params.iter().enumerate() {
            for (key, slot) in [(format!("m.{name}"), &mut self.m[i]), (format!("v.{name}"), &mut self.v[i])] {
                let t = find(&key).ok_or_else(|| format!("optimizer state lacks {key}"))?;
                if t.size() != p.size() {
                    return Err(format!("optimizer state {key} has shape {:?}, expected {:?}", t.size(), p.size()));
                }
                tch::no_grad(|| slot.copy_(t));
            }
        }
        self.step = step;
        Ok(())
    }
}

/// `target <- tau * source + (1 - tau) * target`, variable by variable (matched by name).
pub fn soft_update(target: &nn::VarStore, source: &nn::VarStore, tau: f64) {
    let src = source.variables();
    tch::no_grad(|| {
        for (name, mut t) in target.variables() {
            if let Some(s) = src.get(&name) {
                let _ = t.lerp_(s, tau);
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn adam_matches_the_closed_form_first_steps() {
        let vs = nn::VarStore::new(Device::Cpu);
        let x = vs.root().var("x", &[1], nn::Init::Const(1.0));
        let mut opt = Adam::new(&vs, 0.1, None);
        // f = x^2, grad 2x. Step 1: m = 0.1 g, v = 0.001 g^2, m_hat = g, v_hat = g^2 -> x -= 0.1 * sign(g).
        let loss = (&x * &x).sum(Kind::Float);
        opt.zero_grad();
        loss.backward();
        opt.step();
        let x1 = x.double_value(&[0]);
        assert!((x1 - 0.9).abs() < 1e-6, "{x1}");
        // Step 2 by hand.
        let (g1, g2) = (2.0, 2.0 * x1);
        let m = 0.9 * (0.1 * g1) + 0.1 * g2;
        let v = 0.999 * (0.001 * g1 * g1) + 0.001 * g2 * g2;
        let expected = x1 - 0.1 * (m / (1.0 - 0.81)) / ((v / (1.0 - 0.999f64.powi(2))).sqrt() + 1e-8);
        let loss = (&x * &x).sum(Kind::Float);
        opt.zero_grad();
        loss.backward();
        opt.step();
        assert!((x.double_value(&[0]) - expected).abs() < 1e-6);
    }

    #[test]
    fn soft_update_is_a_convex_combination() {
        let target = nn::VarStore::new(Device::Cpu);
        let source = nn::VarStore::new(Device::Cpu);
        let t = target.root().var("w", &[3], nn::Init::Const(1.0));
        let _s = source.root().var("w", &[3], nn::Init::Const(3.0));
        soft_update(&target, &source, 0.25);
        // 0.25 * 3 + 0.75 * 1 = 1.5
        assert_eq!(Vec::<f32>::try_from(&t).unwrap(), vec![1.5, 1.5, 1.5]);
        soft_update(&target, &source, 1.0);
        assert_eq!(Vec::<f32>::try_from(&t).unwrap(), vec![3.0, 3.0, 3.0]);
    }

    #[test]
    fn clipping_bounds_the_global_norm() {
        let vs = nn::VarStore::new(Device::Cpu);
        let a = vs.root().var("a", &[2], nn::Init::Const(3.0));
        let b = vs.root().var("b", &[1], nn::Init::Const(4.0));
        let mut opt = Adam::new(&vs, 0.1, None);
        // grads: 2a = (6, 6), 2b = (8): norm sqrt(36+36+64) = sqrt(136)
        let loss = (&a * &a).sum(Kind::Float) + (&b * &b).sum(Kind::Float);
        opt.zero_grad();
        loss.backward();
        let before = opt.clip_grad_norm(1.0);
        assert!((before - 136f64.sqrt()).abs() < 1e-4);
        let after = opt.clip_grad_norm(0.0);
        assert!((after - 1.0).abs() < 1e-4, "{after}");
    }
}
