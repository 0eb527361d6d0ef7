//! Whole episodes → padded tensors for BPTT.

use std::sync::Arc;

use contract::Episode;
use tch::{Device, Tensor};

/// `N` episodes padded to the longest, `T` steps. Index `t` is the paper's `t + 1`.
#[derive(Debug)]
pub struct Batch {
    /// `[N, T+1, obs]`: `o_1 .. o_{T+1}` (padding zero).
    pub obs: Tensor,
    /// `[N, T+1, act]`: the action *before* each observation, `a_0 = 0, a_1 .. a_T`.
    pub prev_action: Tensor,
    /// `[N, T, act]`: `a_1 .. a_T`.
    pub action: Tensor,
    /// `[N, T]`.
    pub reward: Tensor,
    /// `[N, T]`: 1 on real steps, 0 on padding.
    pub mask: Tensor,
    /// `[N, T]`: 0 on a step that reached a terminal state (no bootstrap), 1 otherwise — truncated steps
    /// bootstrap.
    pub not_done: Tensor,
    pub steps: usize,
}

impl Batch {
    pub fn new(episodes: &[Arc<Episode>], device: Device) -> Batch {
        let n = episodes.len();
        let t = episodes.iter().map(|e| e.len()).max().unwrap_or(0);
        let (od, ad) = episodes.first().map_or((0, 0), |e| (e.obs_dim, e.act_dim));
        let mut obs = vec![0.0f32; n * (t + 1) * od];
        let mut prev = vec![0.0f32; n * (t + 1) * ad];
        let mut act = vec![0.0f32; n * t * ad];
        let mut rew = vec![0.0f32; n * t];
        let mut mask = vec![0.0f32; n * t];
        let mut not_done = vec![1.0f32; n * t];
        for (i, e) in episodes.iter().enumerate() {
            let len = e.len();
            obs[i * (t + 1) * od..][..(len + 1) * od].copy_from_slice(&e.observations);
            prev[(i * (t + 1) + 1) * ad..][..len * ad].copy_from_slice(&e.actions);
            act[i * t * ad..][..len * ad].copy_from_slice(&e.actions);
            rew[i * t..][..len].copy_from_slice(&e.rewards);
            mask[i * t..][..len].fill(1.0);
            if e.terminated {
                not_done[i * t + len - 1] = 0.0;
            }
        }
        let (n, t, od, ad) = (n as i64, t as i64, od as i64, ad as i64);
        let to = |v: &[f32], shape: &[i64]| Tensor::from_slice(v).reshape(shape).to_device(device);
        Batch {
            obs: to(&obs, &[n, t + 1, od]),
            prev_action: to(&prev, &[n, t + 1, ad]),
            action: to(&act, &[n, t, ad]),
            reward: to(&rew, &[n, t]),
            mask: to(&mask, &[n, t]),
            not_done: to(&not_done, &[n, t]),
            steps: episodes.iter().map(|e| e.len()).sum(),
        }
    }
}
