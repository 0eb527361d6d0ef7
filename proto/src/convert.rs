//! Conversions between the domain types of `contract` (episodes, policy snapshots) and their wire forms
//! in [`crate::v1`]. Here only the enums are checked; an episode is validated where it is stored
//! (`contract::Episode::validate`), a snapshot where it is made runnable (`policy::Policy`).

use contract::{
    Architecture, ConvLayer, CoreKind, Episode, FrameShape, NamedTensor, OutputKind, PolicyError, PolicySnapshot,
};

use crate::v1;

impl From<&PolicySnapshot> for v1::PolicySnapshot {
    fn from(s: &PolicySnapshot) -> Self {
        let a = &s.arch;
        v1::PolicySnapshot {
            version: s.version,
            learner_step: s.learner_step,
            arch: Some(v1::Architecture {
                obs_dim: a.obs_dim as u32,
                act_dim: a.act_dim as u32,
                frame_height: a.frame.map_or(0, |f| f.height as u32),
                frame_width: a.frame.map_or(0, |f| f.width as u32),
                conv: a
                    .conv
                    .iter()
                    .map(|c| v1::ConvLayer {
                        channels: c.channels as u32,
                        kernel: c.kernel as u32,
                        stride: c.stride as u32,
                    })
                    .collect(),
                obs_embed: a.obs_embed as u32,
                act_embed: a.act_embed as u32,
                core: match a.core {
                    CoreKind::Lstm => v1::Core::Lstm,
                    CoreKind::Gru => v1::Core::Gru,
                    CoreKind::Rnn => v1::Core::Rnn,
                    CoreKind::None => v1::Core::None,
                } as i32,
                hidden: a.hidden as u32,
                head: a.head.iter().map(|&h| h as u32).collect(),
                output: match a.output {
                    OutputKind::Deterministic => v1::Output::Deterministic,
                    OutputKind::Gaussian => v1::Output::Gaussian,
                } as i32,
                skip: a.skip,
            }),
            tensors: s
                .tensors
                .iter()
                .map(|t| v1::Tensor {
                    name: t.name.clone(),
                    shape: t.shape.iter().map(|&d| d as u64).collect(),
                    data: t.data.clone(),
                })
                .collect(),
        }
    }
}

impl TryFrom<v1::PolicySnapshot> for PolicySnapshot {
    type Error = PolicyError;

    fn try_from(s: v1::PolicySnapshot) -> Result<Self, PolicyError> {
        let bad = |m: &str| PolicyError::Architecture(m.to_owned());
        let a = s.arch.ok_or_else(|| bad("snapshot has no architecture"))?;
        let core = match v1::Core::try_from(a.core) {
            Ok(v1::Core::Lstm) => CoreKind::Lstm,
            Ok(v1::Core::Gru) => CoreKind::Gru,
            Ok(v1::Core::Rnn) => CoreKind::Rnn,
            Ok(v1::Core::None) => CoreKind::None,
            _ => return Err(bad("unknown or unspecified core")),
        };
        let output = match v1::Output::try_from(a.output) {
            Ok(v1::Output::Deterministic) => OutputKind::Deterministic,
            Ok(v1::Output::Gaussian) => OutputKind::Gaussian,
            _ => return Err(bad("unknown or unspecified output")),
        };
        let frame = (a.frame_height > 0 || a.frame_width > 0)
            .then_some(FrameShape { height: a.frame_height as usize, width: a.frame_width as usize });
        Ok(PolicySnapshot {
            version: s.version,
            learner_step: s.learner_step,
            arch: Architecture {
                obs_dim: a.obs_dim as usize,
                act_dim: a.act_dim as usize,
                frame,
                conv: a
                    .conv
                    .iter()
                    .map(|c| ConvLayer {
                        channels: c.channels as usize,
                        kernel: c.kernel as usize,
                        stride: c.stride as usize,
                    })
                    .collect(),
                obs_embed: a.obs_embed as usize,
                act_embed: a.act_embed as usize,
                core,
                hidden: a.hidden as usize,
                head: a.head.iter().map(|&h| h as usize).collect(),
                output,
                skip: a.skip,
            },
            tensors: s
                .tensors
                .into_iter()
                .map(|t| NamedTensor {
                    name: t.name,
                    shape: t.shape.iter().map(|&d| d as usize).collect(),
                    data: t.data,
                })
                .collect(),
        })
    }
}

impl From<v1::Episode> for Episode {
    fn from(e: v1::Episode) -> Self {
        Episode {
            actor_id: e.actor_id,
            seq: e.seq,
            policy_version: e.policy_version,
            obs_dim: e.obs_dim as usize,
            act_dim: e.act_dim as usize,
            observations: e.observations,
            actions: e.actions,
            rewards: e.rewards,
            terminated: e.terminated,
            truncated: e.truncated,
        }
    }
}

impl From<&Episode> for v1::Episode {
    fn from(e: &Episode) -> Self {
        v1::Episode {
            actor_id: e.actor_id,
            seq: e.seq,
            policy_version: e.policy_version,
            obs_dim: e.obs_dim as u32,
            act_dim: e.act_dim as u32,
            observations: e.observations.clone(),
            actions: e.actions.clone(),
            rewards: e.rewards.clone(),
            terminated: e.terminated,
            truncated: e.truncated,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use policy::bench::random_snapshot;

    #[test]
    fn snapshots_round_trip_through_the_wire_form() {
        let arch = Architecture {
            obs_dim: 16 * 16 + 1,
            act_dim: 2,
            frame: Some(FrameShape { height: 16, width: 16 }),
            conv: vec![ConvLayer { channels: 4, kernel: 4, stride: 2 }],
            obs_embed: 8,
            act_embed: 4,
            core: CoreKind::Gru,
            hidden: 6,
            head: vec![5, 3],
            output: OutputKind::Gaussian,
            skip: true,
        };
        let snap = random_snapshot(arch, 1);
        let back = PolicySnapshot::try_from(v1::PolicySnapshot::from(&snap)).unwrap();
        assert_eq!(back, snap);
        let mut wire = v1::PolicySnapshot::from(&snap);
        wire.arch.as_mut().unwrap().core = 99;
        assert!(PolicySnapshot::try_from(wire).unwrap_err().to_string().contains("core"));
    }
}
