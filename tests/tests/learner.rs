//! The learner's mathematics: snapshot parity with the plain-Rust policy, BPTT gradients against finite
//! differences, the re-parameterisation gradient, masking of padding, and bootstrapping at episode ends.

use std::sync::Arc;

use contract::Episode;
use contract::{ConvLayer, CoreKind, OutputKind};
use learner::agent::{Agent, AgentConfig, Algorithm, LrDecay};
use learner::batch::Batch;
use learner::nets::{Actor, Critic, NetConfig};
use policy::Policy;
use tasks::rng::SplitMix64;
use tasks::{FrameShape, TaskName, TaskSpec};
use tch::{Device, Kind, Tensor, nn};

fn spec(obs_dim: usize, act_dim: usize, frame: Option<FrameShape>) -> TaskSpec {
    TaskSpec { name: TaskName::Pendulum, full: false, obs_dim, act_dim, horizon: 200, control_dt: 0.05, frame }
}

fn random(rng: &mut SplitMix64, n: usize, scale: f64) -> Vec<f32> {
    (0..n).map(|_| (rng.uniform(-1.0, 1.0) * scale) as f32).collect()
}

/// Runs the tch actor over a whole sequence and the plain-Rust policy step by step, with the kernels this
/// CPU picks and with the portable ones forced; returns the largest absolute difference of the raw
/// outputs over both.
fn parity(net: &NetConfig, task: &TaskSpec, output: OutputKind, steps: usize) -> f32 {
    let arch = net.actor_arch(task, output);
    let _rng = learner::agent::torch_rng();
    let vs = nn::VarStore::new(Device::Cpu);
    let actor = Actor::new(&vs.root(), &arch);
    // Larger weights than the init so every unit and gate is exercised, not just the near-linear regime.
    tch::no_grad(|| {
        for (_, mut v) in vs.variables() {
            let noise = Tensor::randn(v.size(), (Kind::Float, Device::Cpu)) * 0.1;
            let _ = v.g_add_(&noise);
        }
    });
    let snapshot = learner::nets::snapshot(&vs, &arch, 1, 0);
    let mut rng = SplitMix64::new(9);
    let obs = random(&mut rng, steps * task.obs_dim, 1.0);
    let prev = random(&mut rng, steps * task.act_dim, 1.0);
    let tch_out = tch::no_grad(|| {
        let o = Tensor::from_slice(&obs).reshape([1, steps as i64, task.obs_dim as i64]);
        let p = Tensor::from_slice(&prev).reshape([1, steps as i64, task.act_dim as i64]);
        actor.forward(&o, &p)
    });
    let tch_out = Vec::<f32>::try_from(tch_out.flatten(0, -1)).unwrap();
    let out_dim = arch.out_dim();
    let scale = tch_out.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    assert!(scale > 0.1, "outputs of size {scale} would make the comparison meaningless");
    let mut worst = 0.0f32;
    for portable in [false, true] {
        let mut policy = Policy::from_snapshot(&snapshot).expect("a snapshot of the learner's actor loads");
        policy.set_portable(portable);
        assert!(!(portable && policy.uses_avx2()));
        let mut state = policy.initial_state();
        let mut out = vec![0.0f32; out_dim];
        for t in 0..steps {
            policy
                .step(
                    &mut state,
                    &obs[t * task.obs_dim..][..task.obs_dim],
                    &prev[t * task.act_dim..][..task.act_dim],
                    &mut out,
                )
                .unwrap();
            for (a, b) in out.iter().zip(&tch_out[t * out_dim..][..out_dim]) {
                worst = worst.max((a - b).abs());
            }
        }
    }
    worst
}

#[test]
fn plain_rust_policy_matches_the_tch_actor_for_every_cell_with_and_without_skip_and_the_conv_encoder() {
    for core in [CoreKind::Lstm, CoreKind::Gru, CoreKind::Rnn, CoreKind::None] {
        // `skip` (the head also reads the observation embedding) exists for recurrent cores only.
        for skip in if core == CoreKind::None { vec![false] } else { vec![false, true] } {
            for output in [OutputKind::Deterministic, OutputKind::Gaussian] {
                let net = NetConfig { core, skip, ..NetConfig::default() };
                assert_eq!(net.actor_arch(&spec(5, 2, None), output).skip, skip);
                let worst = parity(&net, &spec(5, 2, None), output, 200);
                assert!(worst <= 1e-5, "{core:?} skip {skip} {output:?}: max abs difference {worst}");
            }
        }
    }
    // Pixel encoder: 16x16 frame plus 3 extra features, over a shorter episode (the conv is the slow part).
    let net = NetConfig {
        conv: vec![ConvLayer { channels: 4, kernel: 4, stride: 2 }, ConvLayer { channels: 6, kernel: 3, stride: 1 }],
        ..NetConfig::default()
    };
    let frame = Some(FrameShape { height: 16, width: 16 });
    let worst = parity(&net, &spec(16 * 16 + 3, 1, frame), OutputKind::Deterministic, 200);
    assert!(worst <= 1e-5, "conv: max abs difference {worst}");
}

/// A tiny double-precision actor and critic with a 3-step history, for finite differences.
struct Tiny {
    actor_vs: nn::VarStore,
    critic_vs: nn::VarStore,
    actor: Actor,
    critic: Critic,
    obs: Tensor,
    prev: Tensor,
    action: Tensor,
    target: Tensor,
    nu: Tensor,
}

impl Tiny {
    fn new(core: CoreKind, output: OutputKind) -> Self {
        let _rng = learner::agent::torch_rng();
        tch::manual_seed(3);
        let net = NetConfig { core, hidden: 3, obs_embed: 4, act_embed: 2, head: vec![5], ..NetConfig::default() };
        let task = spec(2, 1, None);
        let mut actor_vs = nn::VarStore::new(Device::Cpu);
        let actor = Actor::new(&actor_vs.root(), &net.actor_arch(&task, output));
        let mut critic_vs = nn::VarStore::new(Device::Cpu);
        let critic = Critic::new(&critic_vs.root(), &net.actor_arch(&task, OutputKind::Deterministic));
        actor_vs.double();
        critic_vs.double();
        // Scale the small output layers up so the gradients are far from zero.
        tch::no_grad(|| {
            for vs in [&actor_vs, &critic_vs] {
                for (name, mut v) in vs.variables() {
                    if name.starts_with("out.") {
                        let _ = v.g_mul_scalar_(300.0);
                    }
                }
            }
        });
        let d = (Kind::Double, Device::Cpu);
        Tiny {
            actor_vs,
            critic_vs,
            actor,
            critic,
            obs: Tensor::randn([2, 3, 2], d),
            prev: Tensor::randn([2, 3, 1], d).tanh(),
            action: Tensor::randn([2, 3, 1], d).tanh(),
            target: Tensor::randn([2, 3], d),
            nu: Tensor::randn([2, 3, 1], d),
        }
    }

    fn actor_loss(&self) -> Tensor {
        let h = self.critic.features(&self.obs, &self.prev).detach();
        -self.critic.q(&h, &self.actor.act(&self.obs, &self.prev, Some(&self.nu))).mean(Kind::Double)
    }

    fn critic_loss(&self) -> Tensor {
        let h = self.critic.features(&self.obs, &self.prev);
        (self.critic.q(&h, &self.action) - &self.target).square().mean(Kind::Double)
    }
}

/// Autograd gradient vs central finite difference for every element of `var`.
fn check_gradient(vs: &nn::VarStore, var: &str, loss: &dyn Fn() -> Tensor) {
    let mut v = vs.variables().remove(var).unwrap_or_else(|| panic!("no variable {var}"));
    for (_, mut p) in vs.variables() {
        p.zero_grad();
    }
    loss().backward();
    let grad = Vec::<f64>::try_from(v.grad().flatten(0, -1)).unwrap();
    let n = grad.len();
    let eps = 1e-6;
    let mut checked_nonzero = 0;
    for i in 0..n {
        let bump = |delta: f64| {
            tch::no_grad(|| {
                let flat = v.view([-1]);
                let _ = flat.get(i as i64).g_add_scalar_(delta);
            });
        };
        bump(eps);
        let up = tch::no_grad(|| loss().double_value(&[]));
        bump(-2.0 * eps);
        let down = tch::no_grad(|| loss().double_value(&[]));
        bump(eps);
        let fd = (up - down) / (2.0 * eps);
        let tol = 1e-6 + 1e-4 * fd.abs().max(grad[i].abs());
        assert!((fd - grad[i]).abs() < tol, "{var}[{i}]: autograd {} vs finite difference {fd}", grad[i]);
        checked_nonzero += usize::from(grad[i].abs() > 1e-8);
    }
    assert!(checked_nonzero * 2 >= n, "{var}: most gradients should be non-zero ({checked_nonzero}/{n})");
    let _ = &mut v;
}

#[test]
fn bptt_gradients_match_finite_differences() {
    for core in [CoreKind::Lstm, CoreKind::Gru, CoreKind::Rnn] {
        let tiny = Tiny::new(core, OutputKind::Deterministic);
        // weight_hh only acts through time: its gradient is pure BPTT.
        check_gradient(&tiny.critic_vs, "core.weight_hh_l0", &|| tiny.critic_loss());
        check_gradient(&tiny.critic_vs, "obs_embed.weight", &|| tiny.critic_loss());
        check_gradient(&tiny.actor_vs, "core.weight_hh_l0", &|| tiny.actor_loss());
        check_gradient(&tiny.actor_vs, "act_embed.weight", &|| tiny.actor_loss());
    }
}

#[test]
fn reparameterisation_gradient_matches_finite_differences() {
    // With nu held fixed, d/dtheta of -Q(h, tanh(mean + std * nu)) through mean and log-std.
    let tiny = Tiny::new(CoreKind::Lstm, OutputKind::Gaussian);
    check_gradient(&tiny.actor_vs, "out.weight", &|| tiny.actor_loss());
    check_gradient(&tiny.actor_vs, "out.bias", &|| tiny.actor_loss());
    check_gradient(&tiny.actor_vs, "core.weight_ih_l0", &|| tiny.actor_loss());
    // And the noise matters: a different nu gives a different loss.
    let other = {
        let _rng = learner::agent::torch_rng();
        Tensor::randn([2, 3, 1], (Kind::Double, Device::Cpu))
    };
    let l1 = tch::no_grad(|| tiny.actor_loss().double_value(&[]));
    let h = tiny.critic.features(&tiny.obs, &tiny.prev).detach();
    let l2 = tch::no_grad(|| {
        (-tiny.critic.q(&h, &tiny.actor.act(&tiny.obs, &tiny.prev, Some(&other))).mean(Kind::Double)).double_value(&[])
    });
    assert!((l1 - l2).abs() > 1e-9);
}

fn episode(seq: u64, steps: usize, terminated: bool, rng: &mut SplitMix64) -> Arc<Episode> {
    Arc::new(Episode {
        actor_id: 0,
        seq,
        policy_version: 0,
        obs_dim: 2,
        act_dim: 1,
        observations: random(rng, (steps + 1) * 2, 1.0),
        actions: random(rng, steps, 1.0),
        rewards: random(rng, steps, 1.0),
        terminated,
        truncated: !terminated,
    })
}

fn agent(algorithm: Algorithm) -> Agent {
    let config = AgentConfig {
        algorithm,
        actor: NetConfig { hidden: 8, head: vec![16], ..NetConfig::default() },
        critic: NetConfig { hidden: 8, head: vec![16], ..NetConfig::default() },
        ..AgentConfig::default()
    };
    Agent::new(config, &spec(2, 1, None), 1, Device::Cpu).unwrap()
}

#[test]
fn padded_steps_contribute_nothing() {
    let mut rng = SplitMix64::new(4);
    let eps = [episode(0, 5, false, &mut rng), episode(1, 9, false, &mut rng)];
    for algorithm in [Algorithm::Rdpg, Algorithm::Ddpg] {
        let mut a = agent(algorithm);
        let mut b = agent(algorithm);
        let clean = Batch::new(&eps, Device::Cpu);
        let dirty = Batch::new(&eps, Device::Cpu);
        // Garbage in the padding of the short episode (its steps 5.. and observations 6..).
        let _ = dirty.reward.narrow(1, 5, 4).get(0).fill_(1e3);
        let _ = dirty.action.narrow(1, 5, 4).get(0).fill_(0.9);
        let _ = dirty.obs.narrow(1, 6, 4).get(0).fill_(-7.0);
        let _ = dirty.prev_action.narrow(1, 6, 4).get(0).fill_(0.3);
        assert_eq!(a.critic_loss(&clean), b.critic_loss(&dirty));
        let sa = a.update(&clean);
        let sb = b.update(&dirty);
        assert_eq!((sa.critic_loss, sa.actor_loss), (sb.critic_loss, sb.actor_loss));
        assert_eq!(a.snapshot(1).tensors, b.snapshot(1).tensors, "{algorithm:?}: same update despite garbage");
        // While changing a real step does change it.
        let real = Batch::new(&eps, Device::Cpu);
        let _ = real.reward.narrow(1, 4, 1).get(0).fill_(1e3);
        assert_ne!(a.critic_loss(&clean), a.critic_loss(&real));
    }
}

#[test]
fn terminated_steps_do_not_bootstrap_and_truncated_ones_do() {
    let mut rng = SplitMix64::new(8);
    let truncated = episode(0, 6, false, &mut rng);
    let mut terminated = (*truncated).clone();
    terminated.terminated = true;
    terminated.truncated = false;
    let mut a = agent(Algorithm::Rdpg);
    let y_trunc = a.targets(&Batch::new(&[truncated.clone()], Device::Cpu));
    let y_term = a.targets(&Batch::new(&[Arc::new(terminated)], Device::Cpu));
    let (yt, ye) =
        (Vec::<f32>::try_from(y_trunc.flatten(0, -1)).unwrap(), Vec::<f32>::try_from(y_term.flatten(0, -1)).unwrap());
    // Identical before the last step; at the last step the terminated target is the reward alone.
    assert_eq!(&yt[..5], &ye[..5]);
    assert_eq!(ye[5], truncated.rewards[5]);
    assert!((yt[5] - truncated.rewards[5]).abs() > 1e-7, "truncated target must add gamma * Q'");
}

#[test]
fn twin_critics_take_the_smaller_target_and_leave_the_rest_of_the_seed_unchanged() {
    let mut rng = SplitMix64::new(12);
    let eps: Vec<_> = (0..4).map(|i| episode(i, 30, false, &mut rng)).collect();
    let batch = Batch::new(&eps, Device::Cpu);
    let mut single = agent(Algorithm::Rdpg);
    let mut twin = {
        let mut config = single.config.clone();
        config.twin_critics = true;
        Agent::new(config, &spec(2, 1, None), 1, Device::Cpu).unwrap()
    };
    // The same seed draws the same actor and first critic: the second is built after them.
    assert_eq!(single.snapshot(0).tensors, twin.snapshot(0).tensors);
    for (name, x) in single.critic_vs().variables() {
        assert!(x.equal(&twin.critic_vs().variables()[&name]), "{name}");
    }
    // y = r + gamma * min(Q'_1, Q'_2): never above the single critic's target, and below it wherever the
    // second target critic values the next step lower (which, from another init, happens somewhere).
    let flat = |t: Tensor| Vec::<f32>::try_from((t * &batch.mask).flatten(0, -1)).unwrap();
    let (y1, y2) = (flat(single.targets(&batch)), flat(twin.targets(&batch)));
    assert!(y1.iter().zip(&y2).all(|(a, b)| b <= a), "a twin target above the first critic's");
    let lower = y1.iter().zip(&y2).filter(|(a, b)| b < a).count();
    let same = y1.iter().zip(&y2).filter(|(a, b)| b == a).count();
    assert!(lower > 0 && same > 0, "{lower} lower, {same} equal of {}", y1.len());
    // Both critics learn, each on its own: each one's loss on a fixed batch falls by half.
    twin.set_learning_rates(1e-3, 1e-3);
    let before = twin.critic_losses(&batch);
    assert_eq!(before.len(), 2);
    for _ in 0..200 {
        let stats = twin.update(&batch);
        // The second critic's gradient is measured, and it is its own.
        let norm2 = stats.critic2_grad_norm.expect("twin critics report the second critic's gradient norm");
        assert!(norm2.is_finite() && norm2 > 0.0 && norm2 != stats.critic_grad_norm, "{norm2}");
    }
    assert_eq!(single.update(&batch).critic2_grad_norm, None);
    let after = twin.critic_losses(&batch);
    for (i, (b, a)) in before.iter().zip(&after).enumerate() {
        assert!(*a < 0.5 * b, "critic {}: loss {b} -> {a}", i + 1);
    }
}

#[test]
fn the_update_reports_the_losses_that_the_loss_functions_give() {
    // Agent::critic_losses and Agent::actor_loss evaluate the formulas the update runs; the losses an
    // update reports are those of the parameters before its step, so the two must agree, with the halves
    // in turn and side by side, with one critic and with two (deterministic policies, no target noise).
    let mut rng = SplitMix64::new(5);
    let eps: Vec<_> = (0..3).map(|i| episode(i, 25, i == 1, &mut rng)).collect();
    let batch = Batch::new(&eps, Device::Cpu);
    for (twin_critics, threads) in [(false, 1), (false, 2), (true, 2)] {
        let mut a = {
            let mut config = agent(Algorithm::Rdpg).config.clone();
            config.twin_critics = twin_critics;
            config.action_reg = 0.01;
            Agent::new(config, &spec(2, 1, None), 1, Device::Cpu).unwrap()
        };
        a.set_threads(threads).unwrap();
        for _ in 0..3 {
            let (critic, actor) = (a.critic_loss(&batch), a.actor_loss(&batch));
            let stats = a.update(&batch);
            let close = |x: f64, y: f64| (x - y).abs() <= 1e-5 * x.abs().max(1.0);
            assert!(
                close(stats.critic_loss, critic),
                "twin {twin_critics}: critic {} against {critic}",
                stats.critic_loss
            );
            assert!(close(stats.actor_loss, actor), "twin {twin_critics}: actor {} against {actor}", stats.actor_loss);
        }
    }
}

#[test]
fn an_update_changes_the_parameters_and_lowers_the_critic_loss_on_a_fixed_batch() {
    let mut rng = SplitMix64::new(2);
    let eps: Vec<_> = (0..4).map(|i| episode(i, 20, false, &mut rng)).collect();
    for algorithm in [Algorithm::Rdpg, Algorithm::Rsvg0, Algorithm::Ddpg] {
        let mut a = agent(algorithm);
        a.set_learning_rates(1e-3, 1e-3);
        let batch = Batch::new(&eps, Device::Cpu);
        let before = a.snapshot(0);
        let loss0 = a.critic_loss(&batch);
        for _ in 0..200 {
            a.update(&batch);
        }
        let loss1 = a.critic_loss(&batch);
        assert_ne!(a.snapshot(0).tensors, before.tensors, "{algorithm:?}: actor unchanged");
        assert!(loss1 < 0.75 * loss0, "{algorithm:?}: critic loss {loss0} -> {loss1}");
    }
}

#[test]
fn a_learning_rate_decay_scales_the_adam_steps_it_reaches() {
    let mut rng = SplitMix64::new(5);
    let eps: Vec<_> = (0..4).map(|i| episode(i, 20, false, &mut rng)).collect();
    let batch = Batch::new(&eps, Device::Cpu);
    let mut plain = agent(Algorithm::Rdpg);
    let mut decayed = {
        let mut config = plain.config.clone();
        config.lr_decay = Some(LrDecay { from: 0, to: 1, final_factor: 0.25 });
        Agent::new(config, &spec(2, 1, None), 1, Device::Cpu).unwrap()
    };
    let params = |a: &Agent| -> Vec<f32> { a.snapshot(0).tensors.iter().flat_map(|t| t.data.clone()).collect() };
    // The first update runs at the set learning rates, so both agents take the same step.
    let (s0, d0) = (plain.update(&batch), decayed.update(&batch));
    assert_eq!((s0.lr_factor, d0.lr_factor), (1.0, 1.0));
    assert_eq!(params(&plain), params(&decayed));
    let start = params(&plain);
    // From update 1 on the decayed one runs at a quarter: the same Adam moments, a quarter of the step.
    let (s1, d1) = (plain.update(&batch), decayed.update(&batch));
    assert_eq!((s1.lr_factor, d1.lr_factor), (1.0, 0.25));
    let (p, d) = (params(&plain), params(&decayed));
    let (mut full, mut quarter) = (0.0f64, 0.0f64);
    for ((x0, xp), xd) in start.iter().zip(&p).zip(&d) {
        full += f64::from(xp - x0).abs();
        quarter += f64::from(xd - x0).abs();
    }
    assert!(full > 0.0, "the update moved nothing");
    assert!((quarter / full - 0.25).abs() < 0.01, "step ratio {}", quarter / full);
}

#[test]
fn the_actor_loss_sees_the_critic_frozen() {
    // q_frozen computes the same Q as q, but no gradient reaches the critic's weights through it.
    let tiny = Tiny::new(CoreKind::Lstm, OutputKind::Deterministic);
    let h = tiny.critic.features(&tiny.obs, &tiny.prev).detach();
    let a = tiny.actor.act(&tiny.obs, &tiny.prev, None);
    let (q, qf) = (tiny.critic.q(&h, &a), tiny.critic.q_frozen(&h, &a));
    assert!(f64::try_from((&q - &qf).abs().max()).unwrap() < 1e-12);
    for (_, mut p) in tiny.critic_vs.variables().into_iter().chain(tiny.actor_vs.variables()) {
        p.zero_grad();
    }
    (-qf.mean(Kind::Double)).backward();
    for (name, p) in tiny.critic_vs.variables() {
        let g = p.grad();
        assert!(
            !g.defined() || f64::try_from(g.abs().sum(Kind::Double)).unwrap() == 0.0,
            "critic {name} got a gradient"
        );
    }
    let reached: f64 =
        tiny.actor_vs.variables().values().map(|p| f64::try_from(p.grad().abs().sum(Kind::Double)).unwrap()).sum();
    assert!(reached > 0.0, "the actor gets the gradient");
}

#[test]
fn the_halves_side_by_side_give_the_update_done_in_turn() {
    // Two threads for the critic's and the actor's halves change how the work is scheduled, not what is
    // computed: every algorithm's parameters after some updates agree with the one-thread update.
    let mut rng = SplitMix64::new(11);
    let eps: Vec<_> = (0..4).map(|i| episode(i, 12 + i as usize, i == 3, &mut rng)).collect();
    for algorithm in [Algorithm::Rdpg, Algorithm::Rsvg0, Algorithm::Ddpg] {
        let (mut serial, mut split) = (agent(algorithm), agent(algorithm));
        split.set_threads(2).unwrap();
        let batch = Batch::new(&eps, Device::Cpu);
        for _ in 0..5 {
            let (a, b) = (serial.update(&batch), split.update(&batch));
            assert!((a.critic_loss - b.critic_loss).abs() <= 1e-6 * a.critic_loss.abs().max(1.0), "{algorithm:?}");
            assert!((a.actor_loss - b.actor_loss).abs() <= 1e-6 * a.actor_loss.abs().max(1.0), "{algorithm:?}");
        }
        let (a, b) = (serial.snapshot(0), split.snapshot(0));
        for (x, y) in a.tensors.iter().zip(&b.tensors) {
            let worst = x.data.iter().zip(&y.data).map(|(p, q)| (p - q).abs()).fold(0.0f32, f32::max);
            assert!(worst <= 1e-6, "{algorithm:?} {}: differs by {worst}", x.name);
        }
        assert_ne!(a.tensors, agent(algorithm).snapshot(0).tensors, "{algorithm:?}: the updates moved the actor");
    }
}

#[test]
fn the_action_penalty_adds_its_term_to_the_actor_loss_and_pulls_the_policy_off_saturation() {
    // `action_reg` adds `w * |u_t|^2` (u_t the pre-tanh action) to the actor's per-step loss, averaged over
    // the real steps; otherwise the update is the same.
    let mut rng = SplitMix64::new(21);
    let eps: Vec<_> = (0..3).map(|i| episode(i, 10 + 3 * i as usize, false, &mut rng)).collect();
    let batch = Batch::new(&eps, Device::Cpu);
    let t = batch.action.size()[1];
    let preactivation = |ag: &Agent| {
        tch::no_grad(|| {
            ag.actor().act_and_preactivation(&batch.obs.narrow(1, 0, t), &batch.prev_action.narrow(1, 0, t), None).1
        })
    };
    // A policy saturated from the start: its output bias set where tanh is flat.
    let saturated = |algorithm, w| {
        let mut ag = agent(algorithm);
        ag.config.action_reg = w;
        ag.set_learning_rates(0.02, 1e-3);
        tch::no_grad(|| {
            for (name, mut p) in ag.actor_vs().variables() {
                if name == "out.bias" {
                    let _ = p.fill_(6.0);
                }
            }
        });
        ag
    };
    let w = 1e-2;
    for algorithm in [Algorithm::Rdpg, Algorithm::Ddpg] {
        let (mut plain, mut penalised) = (saturated(algorithm, 0.0), saturated(algorithm, w));
        let u = preactivation(&penalised);
        let term = (u.square().sum_dim_intlist(-1, false, Kind::Double) * &batch.mask).sum(Kind::Double)
            / batch.mask.sum(Kind::Double);
        let expected = w * f64::try_from(term).unwrap();
        let (a, b) = (plain.update(&batch), penalised.update(&batch));
        assert!(expected > 0.1, "{algorithm:?}: the test needs a visible penalty, got {expected}");
        assert!(
            (b.actor_loss - a.actor_loss - expected).abs() < 1e-4 * expected,
            "{algorithm:?}: actor loss {} vs {} + {expected}",
            b.actor_loss,
            a.actor_loss
        );
        // Where tanh is flat the critic's gradient cannot move the policy; the penalty's gradient can.
        for _ in 0..200 {
            plain.update(&batch);
            penalised.update(&batch);
        }
        let size = |ag: &Agent| f64::try_from(preactivation(ag).abs().mean(Kind::Double)).unwrap();
        let (before, p, q) = (f64::try_from(u.abs().mean(Kind::Double)).unwrap(), size(&plain), size(&penalised));
        assert!(q < 0.5 * before && q < 0.5 * p, "{algorithm:?}: |u| {before} -> plain {p}, penalised {q}");
    }
}

/// An RDPG agent (seed 5) whose actor and critic both use `net`.
fn agent_with_net(net: NetConfig) -> Agent {
    let config = AgentConfig { actor: net.clone(), critic: net, ..AgentConfig::default() };
    Agent::new(config, &spec(2, 1, None), 5, Device::Cpu).unwrap()
}

#[test]
fn the_forget_bias_moves_only_the_lstm_forget_gates() {
    // forget_bias = 1 shifts bias_ih's forget-gate quarter (libtorch order i, f, g, o) of actor and
    // critic by exactly 1 from the same seed's default init, and nothing else.
    let with =
        |forget_bias| agent_with_net(NetConfig { hidden: 8, head: vec![16], forget_bias, ..NetConfig::default() });
    let (plain, biased) = (with(0.0), with(1.0));
    for (a, b) in [(plain.actor_vs(), biased.actor_vs()), (plain.critic_vs(), biased.critic_vs())] {
        let (va, vb) = (a.variables(), b.variables());
        assert!(va.contains_key("core.bias_ih_l0"), "no LSTM bias among {:?}", va.keys());
        for (name, x) in &va {
            let diff = &vb[name] - x;
            let expected = if name == "core.bias_ih_l0" {
                Tensor::cat(
                    &[
                        Tensor::zeros([8], (Kind::Float, Device::Cpu)),
                        Tensor::ones([8], (Kind::Float, Device::Cpu)),
                        Tensor::zeros([16], (Kind::Float, Device::Cpu)),
                    ],
                    0,
                )
            } else {
                diff.zeros_like()
            };
            let err = f64::try_from((diff - expected).abs().max()).unwrap();
            assert!(err < 1e-6, "{name}: off by {err}");
        }
    }
}

#[test]
fn chrono_spreads_the_forget_gates_over_the_horizon_and_closes_the_input_gates_by_as_much() {
    // chrono = T adds ln(U(1, T-1)) to each forget-gate bias and subtracts the same from that unit's
    // input-gate bias; the cell and output gates and every other variable keep the seed's default init.
    let with = |chrono| agent_with_net(NetConfig { hidden: 32, head: vec![16], chrono, ..NetConfig::default() });
    let (plain, chrono) = (with(0), with(100));
    let max_shift = 99f64.ln();
    for (a, b) in [(plain.actor_vs(), chrono.actor_vs()), (plain.critic_vs(), chrono.critic_vs())] {
        let (va, vb) = (a.variables(), b.variables());
        for (name, x) in &va {
            let diff = &vb[name] - x;
            if name != "core.bias_ih_l0" {
                let err = f64::try_from(diff.abs().max()).unwrap();
                assert!(err < 1e-6, "{name}: moved by {err}");
                continue;
            }
            let (input, forget, rest) = (diff.narrow(0, 0, 32), diff.narrow(0, 32, 32), diff.narrow(0, 64, 64));
            let at = |t: &Tensor, f: fn(&Tensor) -> Tensor| f64::try_from(f(t)).unwrap();
            assert!(at(&rest, |t| t.abs().max()) < 1e-6, "cell/output gates moved");
            assert!(at(&(&input + &forget), |t| t.abs().max()) < 1e-5, "input shift is not minus the forget shift");
            let (lo, hi) = (at(&forget, |t| t.min()), at(&forget, |t| t.max()));
            assert!(lo >= 0.0 && hi <= max_shift + 1e-5, "forget shifts in [{lo}, {hi}], not in [0, ln 99]");
            // 32 draws of ln(U(1, 99)) spread over most of the range, not one value for all units.
            assert!(hi - lo > 1.0 && hi > 3.0, "forget shifts in [{lo}, {hi}] are not spread");
        }
    }
    let refused = |net: NetConfig| {
        let config = AgentConfig { actor: net, ..AgentConfig::default() };
        Agent::new(config, &spec(2, 1, None), 5, Device::Cpu).map(|_| ()).unwrap_err()
    };
    let err = refused(NetConfig { chrono: 100, forget_bias: 1.0, ..NetConfig::default() });
    assert!(err.contains("chrono") && err.contains("forget_bias"), "{err}");
    assert!(refused(NetConfig { chrono: 2, ..NetConfig::default() }).contains(">= 3"));
    let err = refused(NetConfig { chrono: 100, core: CoreKind::Gru, ..NetConfig::default() });
    assert!(err.contains("LSTM"), "{err}");
}

#[test]
fn a_critic_reading_the_first_observation_sees_it_at_every_step_and_bad_indices_are_refused() {
    let task = spec(2, 1, None);
    let ddpg = |first: Vec<usize>| {
        let net = NetConfig { head: vec![16], ..NetConfig::default() };
        let config = AgentConfig {
            algorithm: Algorithm::Ddpg,
            critic_first_obs: first,
            actor: net.clone(),
            critic: net,
            ..AgentConfig::default()
        };
        Agent::new(config, &task, 3, Device::Cpu)
    };
    let mut rng = SplitMix64::new(8);
    let eps = [episode(0, 6, false, &mut rng)];
    let batch = Batch::new(&eps, Device::Cpu);
    let moved = batch.obs.copy();
    // A different o_1 feature 1; every later observation is the same.
    let _ = moved.narrow(1, 0, 1).narrow(2, 1, 1).g_add_scalar_(0.8);
    let q_late = |agent: &Agent, obs: &Tensor| {
        tch::no_grad(|| {
            let c = agent.critic();
            c.q(&c.features(obs, &batch.prev_action.narrow(1, 0, 6)), &batch.action).narrow(1, 1, 5)
        })
    };
    let obs = batch.obs.narrow(1, 0, 6);
    let (obs_moved, plain, reading) = (moved.narrow(1, 0, 6), ddpg(vec![]).unwrap(), ddpg(vec![1]).unwrap());
    // A feed-forward critic sees only o_t ...
    let unchanged = (q_late(&plain, &obs) - q_late(&plain, &obs_moved)).abs().max().double_value(&[]);
    assert_eq!(unchanged, 0.0);
    // ... unless it reads o_1's feature 1 beside it, at every step.
    let changed = (q_late(&reading, &obs) - q_late(&reading, &obs_moved)).abs();
    let smallest = changed.min().double_value(&[]);
    assert!(smallest > 0.0, "Q(h_t, a_t) for t > 1 ignored o_1: {changed:?}");
    // The update runs with it.
    let mut reading = reading;
    let stats = reading.update(&batch);
    assert!(stats.critic_loss.is_finite());

    for (bad, needle) in [(vec![2], "outside"), (vec![1, 1], "twice")] {
        let err = ddpg(bad).unwrap_err();
        assert!(err.contains("critic_first_obs") && err.contains(needle), "{err}");
    }
}

#[test]
fn an_observation_scale_multiplies_what_every_network_reads_and_is_folded_into_the_actors_snapshot() {
    let task = spec(2, 1, None);
    let scale = vec![5.0, 0.5];
    let agent = |obs_scale: Vec<f64>| {
        let config = AgentConfig { critic_first_obs: vec![1], obs_scale, ..AgentConfig::default() };
        Agent::new(config, &task, 4, Device::Cpu)
    };
    let (scaled, plain) = (agent(scale.clone()).unwrap(), agent(vec![]).unwrap());
    let mut rng = SplitMix64::new(12);
    let eps = [episode(0, 30, false, &mut rng)];
    let batch = Batch::new(&eps, Device::Cpu);
    let (obs, prev) = (batch.obs.narrow(1, 0, 30), batch.prev_action.narrow(1, 0, 30));
    let by_hand = &obs * Tensor::from_slice(&[5.0f32, 0.5]);
    let gap = |a: &Tensor, b: &Tensor| (a - b).abs().max().double_value(&[]);
    tch::no_grad(|| {
        // The same seed draws the same weights; the scaled agent reads `s * o` where the plain one reads `o`.
        let actor = gap(&scaled.actor().forward(&obs, &prev), &plain.actor().forward(&by_hand, &prev));
        assert!(actor <= 1e-6, "actor: {actor}");
        let q = |a: &Agent, o: &Tensor| a.critic().q(&a.critic().features(o, &prev), &batch.action);
        let critic = gap(&q(&scaled, &obs), &q(&plain, &by_hand));
        assert!(critic <= 1e-6, "critic (o_1's feature 1 included): {critic}");
        assert!(gap(&q(&scaled, &obs), &q(&plain, &obs)) > 1e-4, "the scale changed nothing");
    });
    // The actors read raw observations: the snapshot carries the scale in its embedding.
    let mut policy = Policy::from_snapshot(&scaled.snapshot(1)).unwrap();
    let want = tch::no_grad(|| scaled.actor().forward(&obs, &prev));
    let want = Vec::<f32>::try_from(want.flatten(0, -1)).unwrap();
    let (o, p) =
        (Vec::<f32>::try_from(obs.flatten(0, -1)).unwrap(), Vec::<f32>::try_from(prev.flatten(0, -1)).unwrap());
    let mut state = policy.initial_state();
    let mut out = [0.0f32];
    for t in 0..30 {
        policy.step(&mut state, &o[2 * t..2 * t + 2], &p[t..t + 1], &mut out).unwrap();
        assert!((out[0] - want[t]).abs() <= 1e-5, "step {t}: policy {} against the tch actor {}", out[0], want[t]);
    }

    for (bad, needle) in
        [(vec![1.0], "1 factors"), (vec![1.0, 0.0], "factor 1 must be positive"), (vec![f64::NAN, 1.0], "factor 0")]
    {
        let err = agent(bad).unwrap_err();
        assert!(err.contains("obs_scale") && err.contains(needle), "{err}");
    }
    let pixels = spec(16 * 16, 1, Some(FrameShape { height: 16, width: 16 }));
    let config = AgentConfig { obs_scale: vec![1.0; 256], ..AgentConfig::default() };
    let err = Agent::new(config, &pixels, 1, Device::Cpu).unwrap_err();
    assert!(err.contains("obs_scale") && err.contains("pixels"), "{err}");
}
