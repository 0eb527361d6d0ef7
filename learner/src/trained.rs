//! A network as Algorithm 1 trains it: its weights and the module that reads them, a target copy that
//! follows them slowly, and the Adam that moves them — one value per network of the agent.

use tch::nn;

use crate::adam::{Adam, soft_update};

/// One trained network `N` (an `Actor` or a `Critic`) with its target and optimiser. A checkpoint
/// saves the three under the network's `name`: `name.*` (weights), `target_name.*` and `opt_name.*`.
#[derive(Debug)]
pub(crate) struct Trained<N> {
    /// `actor`, `critic` or `critic2`: the checkpoint prefixes' stem.
    pub(crate) name: &'static str,
    /// The weights.
    pub(crate) vs: nn::VarStore,
    /// The network over `vs`.
    pub(crate) net: N,
    /// The target network's weights: a frozen copy of `vs` at the start, then moved towards it by
    /// [`Trained::move_target`] (`w' <- tau w + (1 - tau) w'`).
    pub(crate) target_vs: nn::VarStore,
    /// The target network over `target_vs`.
    pub(crate) target: N,
    /// Adam over `vs`, with its own moments.
    pub(crate) opt: Adam,
}

impl<N> Trained<N> {
    /// `net` over `vs`, and `target` over `target_vs` built the same way: the target's weights become a
    /// copy of `vs` and are frozen; Adam starts at `lr` (times `scaled`'s factor for its name prefix).
    pub(crate) fn new(
        name: &'static str,
        (vs, net): (nn::VarStore, N),
        (mut target_vs, target): (nn::VarStore, N),
        lr: f64,
        scaled: Option<(&str, f64)>,
    ) -> Result<Self, String> {
        target_vs.copy(&vs).map_err(|e| format!("copying {name} into its target: {e}"))?;
        target_vs.freeze();
        let opt = Adam::new(&vs, lr, scaled);
        Ok(Trained { name, vs, net, target_vs, target, opt })
    }

    /// Readies an update at learning rate `lr`: the gradients are zeroed.
    pub(crate) fn begin(&mut self, lr: f64) {
        self.opt.lr = lr;
        self.opt.zero_grad();
    }

    /// Step 4 for this network: clips its gradient to a global norm of `clip` and takes Adam's step;
    /// returns the norm before clipping.
    pub(crate) fn step(&mut self, clip: f64) -> f64 {
        let norm = self.opt.clip_grad_norm(clip);
        self.opt.step();
        norm
    }

    /// The weights and the target's, with the prefixes a checkpoint gives their tensors.
    pub(crate) fn stores(&self) -> [(String, &nn::VarStore); 2] {
        [(format!("{}.", self.name), &self.vs), (format!("target_{}.", self.name), &self.target_vs)]
    }

    /// The soft target update `w' <- tau w + (1 - tau) w'`.
    pub(crate) fn move_target(&self, tau: f64) {
        soft_update(&self.target_vs, &self.vs, tau);
    }
}
