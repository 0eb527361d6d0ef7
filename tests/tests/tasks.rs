//! The task suite's contract, checked on every task through the public `Task` interface.

use tasks::rng::SplitMix64;
use tasks::scripted::{self, episode_return, random_action};
use tasks::{self, Task, TaskConfig, TaskError, TaskEvent, TaskName};

fn make(name: TaskName, full: bool) -> Box<dyn Task> {
    tasks::make(&TaskConfig::new(name).full(full)).expect("every task builds")
}

/// Rolls out one episode with seeded random actions; returns the observations and rewards.
fn rollout(task: &mut dyn Task, seed: u64, action_seed: u64) -> (Vec<Vec<f32>>, Vec<f32>) {
    let spec = task.spec().clone();
    let mut rng = SplitMix64::new(action_seed);
    let mut action = vec![0.0f32; spec.act_dim];
    let mut observations = vec![task.reset_vec(seed).unwrap()];
    let mut rewards = Vec::new();
    loop {
        random_action(&mut rng, &mut action);
        let tr = task.step_vec(&action).unwrap();
        observations.push(tr.observation);
        rewards.push(tr.reward);
        if tr.truncated || tr.terminated {
            return (observations, rewards);
        }
    }
}

const HORIZONS: [(TaskName, usize); 7] = [
    (TaskName::Pendulum, 200),
    (TaskName::Cartpole, 350),
    (TaskName::Reacher, 80),
    (TaskName::Gripper, 100),
    (TaskName::Watermaze, 200),
    (TaskName::PixelPendulum, 200),
    (TaskName::PixelReacher, 40),
];

#[test]
fn same_seed_same_actions_is_bit_identical_and_different_seeds_differ() {
    for name in TaskName::ALL {
        for full in [false, true] {
            let mut a = make(name, full);
            let mut b = make(name, full);
            let (obs_a, rew_a) = rollout(a.as_mut(), 11, 5);
            let (obs_b, rew_b) = rollout(b.as_mut(), 11, 5);
            let bits = |v: &[Vec<f32>]| v.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&obs_a), bits(&obs_b), "{name} full={full}: observations differ");
            assert_eq!(rew_a, rew_b, "{name} full={full}: rewards differ");
            // The same instance, reset again, replays the episode too.
            let (obs_a2, _) = rollout(a.as_mut(), 11, 5);
            assert_eq!(bits(&obs_a), bits(&obs_a2), "{name} full={full}: reset does not restart cleanly");
            let (obs_c, _) = rollout(a.as_mut(), 12, 5);
            assert_ne!(obs_a[0], obs_c[0], "{name} full={full}: seeds 11 and 12 start the same");
        }
    }
}

#[test]
fn horizons_are_the_briefs_and_end_in_truncation() {
    for (name, horizon) in HORIZONS {
        let mut task = make(name, false);
        assert_eq!(task.spec().horizon, horizon, "{name}");
        task.reset_vec(0).unwrap();
        let action = vec![0.0f32; task.spec().act_dim];
        for t in 1..=horizon {
            let tr = task.step_vec(&action).unwrap();
            assert!(!tr.terminated, "{name}: no task terminates");
            assert_eq!(tr.truncated, t == horizon, "{name}: truncated at step {t}");
        }
        let err = task.step_vec(&action).unwrap_err();
        assert!(matches!(err, TaskError::EpisodeOver { .. }), "{name}: {err}");
    }
}

#[test]
fn bad_actions_are_refused_with_a_clear_error_and_change_nothing() {
    for name in TaskName::ALL {
        let mut task = make(name, true);
        let act_dim = task.spec().act_dim;
        let not_reset = task.step_vec(&vec![0.0; act_dim]).unwrap_err();
        assert!(not_reset.to_string().contains("before reset"), "{name}: {not_reset}");

        let mut reference = make(name, true);
        let first = task.reset_vec(3).unwrap();
        reference.reset_vec(3).unwrap();
        let short = task.step_vec(&vec![0.0; act_dim + 1]).unwrap_err();
        assert_eq!(short, TaskError::ActionLength { task: name, expected: act_dim, got: act_dim + 1 });
        assert!(short.to_string().contains(&format!("expected {act_dim}")), "{short}");
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let mut action = vec![0.0; act_dim];
            action[act_dim - 1] = bad;
            let err = task.step_vec(&action).unwrap_err();
            assert!(matches!(err, TaskError::NonFiniteAction { index, .. } if index == act_dim - 1), "{err}");
            assert!(err.to_string().contains("not finite"), "{err}");
        }
        let mut small = vec![0.0; 1];
        assert!(matches!(task.reset(0, &mut small), Err(TaskError::ObservationBuffer { .. })) || act_dim == 0);
        // After all the refusals, the episode continues exactly like one that never saw them.
        let mut obs = vec![0.0; task.spec().obs_dim];
        task.reset(3, &mut obs).unwrap();
        assert_eq!(obs, first);
        let a = task.step_vec(&vec![0.5; act_dim]).unwrap();
        let b = reference.step_vec(&vec![0.5; act_dim]).unwrap();
        assert_eq!(a, b, "{name}");
    }
}

#[test]
fn out_of_range_actions_are_clipped_to_the_unit_box() {
    for name in TaskName::ALL {
        let mut big = make(name, true);
        let mut unit = make(name, true);
        big.reset_vec(9).unwrap();
        unit.reset_vec(9).unwrap();
        let act_dim = big.spec().act_dim;
        for _ in 0..10 {
            let a = big.step_vec(&vec![7.0; act_dim]).unwrap();
            let b = unit.step_vec(&vec![1.0; act_dim]).unwrap();
            assert_eq!(a, b, "{name}");
        }
    }
}

#[test]
fn velocity_free_tasks_observe_no_velocity_and_full_variants_do() {
    // The partial observation is the full one with the hidden part removed...
    for (name, keep) in [(TaskName::Pendulum, 2), (TaskName::Cartpole, 3)] {
        let mut partial = make(name, false);
        let mut full = make(name, true);
        let (po, _) = rollout(partial.as_mut(), 4, 4);
        let (fo, _) = rollout(full.as_mut(), 4, 4);
        for (p, f) in po.iter().zip(&fo) {
            assert_eq!(p.len(), keep, "{name}");
            assert_eq!(&p[..], &f[..keep], "{name}");
        }
    }
    // ...and what full adds is the velocity: it matches the finite difference of the angle.
    let mut full = make(TaskName::Pendulum, true);
    let (fo, _) = rollout(full.as_mut(), 4, 4);
    for w in fo.windows(2) {
        let (a0, a1) = (w[0][1].atan2(w[0][0]), w[1][1].atan2(w[1][0]));
        let d = f64::from(tasks::wrap_angle(f64::from(a1 - a0)) as f32) / 0.05;
        let speed = f64::from(w[1][2]);
        // Semi-implicit Euler moves the angle by the new speed, except where the 8 rad/s clip applies.
        if speed.abs() < 7.9 {
            assert!((d - speed).abs() < 1e-3, "finite difference {d} vs observed speed {speed}");
        }
    }
    let mut cart = make(TaskName::Cartpole, true);
    let (co, _) = rollout(cart.as_mut(), 4, 4);
    for w in co.windows(2) {
        let dx = f64::from(w[1][0] - w[0][0]) / 0.02;
        let v = f64::from(w[1][3]);
        // Two 0.01 s substeps per control step with at most ~10 m/s^2 of push: the mean speed over the
        // step differs from the final one by at most ~0.1 m/s.
        assert!((dx - v).abs() < 0.1 + 0.1 * v.abs(), "cart speed {v} vs finite difference {dx}");
    }
}

#[test]
fn cartpole_pole_length_changes_between_episodes() {
    let mut cart = make(TaskName::Cartpole, true);
    let lengths: Vec<f32> = (0..50).map(|seed| cart.reset_vec(seed).unwrap()[5]).collect();
    assert!(lengths.iter().all(|l| (0.5..=1.5).contains(l)), "{lengths:?}");
    let (lo, hi) = lengths.iter().fold((f32::MAX, f32::MIN), |(lo, hi), &l| (lo.min(l), hi.max(l)));
    assert!(hi - lo > 0.7, "lengths barely vary: {lo}..{hi}");
    // The dynamics differ: the same start and actions with two lengths give different angles.
    let mut c = tasks::Cartpole::new(false).unwrap();
    let mut obs = [0.0f32; 3];
    let mut run = |length: f64| {
        c.reset_with_length(1, length, &mut obs).unwrap();
        for _ in 0..30 {
            c.step(&[0.8], &mut obs).unwrap();
        }
        c.state()[1]
    };
    let (a, b) = (run(0.6), run(1.4));
    assert!((a - b).abs() > 0.1, "pole angle after 30 steps: {a} (0.6 m) vs {b} (1.4 m)");
}

#[test]
fn reacher_shows_the_target_only_at_the_first_step() {
    let mut partial = make(TaskName::Reacher, false);
    let mut full = make(TaskName::Reacher, true);
    for seed in 0..5 {
        let (po, _) = rollout(partial.as_mut(), seed, seed);
        let (fo, _) = rollout(full.as_mut(), seed, seed);
        let target = [fo[0][11], fo[0][12]];
        assert!(target != [0.0, 0.0]);
        assert_eq!([po[0][11], po[0][12], po[0][13]], [target[0], target[1], 1.0], "o_1 shows the target");
        for (t, (p, f)) in po.iter().zip(&fo).enumerate().skip(1) {
            assert_eq!([p[11], p[12], p[13]], [0.0, 0.0, 0.0], "o_{} hides the target", t + 1);
            assert_eq!([f[11], f[12], f[13]], [target[0], target[1], 1.0], "full shows it at o_{}", t + 1);
            assert_eq!(&p[..11], &f[..11]);
        }
    }
}

#[test]
fn gripper_hides_the_home_and_full_shows_it() {
    let mut partial = make(TaskName::Gripper, false);
    let mut full = make(TaskName::Gripper, true);
    let (po, _) = rollout(partial.as_mut(), 2, 2);
    let (fo, _) = rollout(full.as_mut(), 2, 2);
    let home = [fo[0][13], fo[0][14]];
    for (p, f) in po.iter().zip(&fo) {
        assert_eq!(p.len(), 19);
        assert_eq!(&p[..], &f[..19]);
        assert_eq!([f[19], f[20]], home, "home stays where the grip started");
    }
    assert_ne!([fo[50][13], fo[50][14]], home, "random actions move the hand away from home");
}

#[test]
fn watermaze_relocates_after_five_steps_on_the_platform_and_keeps_it() {
    let mut maze = tasks::Watermaze::new(true);
    let mut obs = [0.0f32; 7];
    maze.reset(21, &mut obs).unwrap();
    let platform = maze.platform();
    maze.place(platform, [0.0, 0.0]);
    let mut events = Vec::new();
    for _ in 0..5 {
        let out = maze.step(&[0.0, 0.0], &mut obs).unwrap();
        assert_eq!(out.reward, 1.0);
        events.push(out.event);
    }
    assert_eq!(events[0], Some(TaskEvent::GoalReached));
    assert_eq!(&events[1..4], &[None, None, None]);
    assert_eq!(events[4], Some(TaskEvent::Relocated));
    let p = maze.position();
    assert!((p[0] - platform[0]).hypot(p[1] - platform[1]) >= 0.4, "moved away from the platform");
    assert_eq!(obs[4], 0.0, "the relocated agent is off the platform");
    assert_eq!(maze.platform(), platform, "the platform stays");
    assert_eq!([obs[5], obs[6]], [platform[0] as f32, platform[1] as f32]);
    let out = maze.step(&[0.0, 0.0], &mut obs).unwrap();
    assert_eq!(out.reward, 0.0);
    // The partial variant never shows the platform's place; the platform moves between episodes.
    let mut partial = make(TaskName::Watermaze, false);
    assert_eq!(partial.reset_vec(21).unwrap().len(), 5);
    maze.reset(22, &mut obs).unwrap();
    assert_ne!(maze.platform(), platform);
}

#[test]
fn pixel_reacher_ignores_early_actions_and_cues_only_in_the_first_five_frames() {
    let size = 32 * 32;
    for seed in 0..6 {
        let mut pushed = tasks::PixelReacher::new(false, 32).unwrap();
        let mut still = tasks::PixelReacher::new(false, 32).unwrap();
        let mut full = tasks::PixelReacher::new(true, 32).unwrap();
        let mut o_pushed = pushed.reset_vec(seed).unwrap();
        let mut o_still = still.reset_vec(seed).unwrap();
        let mut o_full = full.reset_vec(seed).unwrap();
        for t in 1..=8 {
            // Frame t (o_t) before step t. `pushed` and `full` share states, so their frames differ only
            // where `full` draws the target that `pushed` no longer shows.
            let diff: Vec<usize> = (0..size).filter(|&i| o_pushed[i] != o_full[i]).collect();
            if t <= 5 {
                assert!(diff.is_empty(), "frame {t} should show the target as full does");
                assert!(o_pushed[..size].iter().any(|&v| v == 0.6), "frame {t} shows the target disc");
            } else {
                assert!(diff.len() >= 4, "frame {t} should hide the target ({} pixels differ)", diff.len());
                assert!(o_pushed[..size].iter().all(|&v| v != 0.6), "frame {t} has no target pixels");
            }
            let a = [1.0f32, -1.0];
            let r1 = pushed.step(&a, &mut o_pushed).unwrap().reward;
            let r2 = still.step(&[0.0, 0.0], &mut o_still).unwrap().reward;
            full.step(&a, &mut o_full).unwrap();
            if t <= 5 {
                assert_eq!(r1, r2, "step {t}: actions are ignored");
                assert_eq!(pushed.joint_angles(), still.joint_angles());
            }
        }
        assert_ne!(pushed.joint_angles(), still.joint_angles(), "actions act from step 6");
        let target = tasks::pixel_reacher::TARGETS[full.target_index()];
        assert_eq!(&o_full[size..], &[target[0] as f32, target[1] as f32]);
    }
    // Both targets occur.
    let mut t = tasks::PixelReacher::new(false, 32).unwrap();
    let picks: usize = (0..40)
        .map(|s| {
            t.reset_vec(s).unwrap();
            t.target_index()
        })
        .sum();
    assert!((8..=32).contains(&picks), "target 1 chosen {picks} times in 40");
}

#[test]
fn pixel_pendulum_sees_a_frame_only() {
    let mut p = make(TaskName::PixelPendulum, false);
    let spec = p.spec().clone();
    let frame = spec.frame.expect("pixel task has a frame");
    assert_eq!((frame.height, frame.width, spec.obs_dim), (32, 32, 1024));
    let obs = p.reset_vec(0).unwrap();
    assert!(obs.iter().all(|v| (0.0..=1.0).contains(v)));
    assert!(obs.iter().sum::<f32>() > 10.0);
    let big = tasks::make(&TaskConfig { frame_size: 64, ..TaskConfig::new(TaskName::PixelPendulum) }).unwrap();
    assert_eq!(big.spec().obs_dim, 64 * 64);
    let full = make(TaskName::PixelPendulum, true);
    assert_eq!(full.spec().obs_dim, 1024 + 3);
}

#[test]
fn rewards_and_pixels_stay_finite_and_bounded() {
    for name in TaskName::ALL {
        let mut task = make(name, false);
        let (obs, rewards) = rollout(task.as_mut(), 8, 8);
        assert!(obs.iter().flatten().all(|v| v.is_finite()), "{name}");
        let bound: (f32, f32) = match name {
            TaskName::Pendulum | TaskName::PixelPendulum => (-16.3, 0.0),
            TaskName::Cartpole => (0.0, 1.0),
            TaskName::Watermaze => (0.0, 1.0),
            TaskName::Reacher => (-0.61, 0.0),
            TaskName::PixelReacher => (-0.5, 0.0),
            TaskName::Gripper => (-1.5, 0.1),
            TaskName::External => unreachable!("not in TaskName::ALL"),
        };
        assert!(rewards.iter().all(|r| (bound.0..=bound.1).contains(r)), "{name}: {rewards:?}");
    }
}

#[test]
fn scripted_controllers_score_far_above_random() {
    for name in TaskName::ALL {
        let Some(controller) = scripted::controller(name) else { continue };
        let mut task = make(name, true);
        let (mut scripted_total, mut random_total) = (0.0, 0.0);
        let episodes = 5;
        for seed in 0..episodes {
            scripted_total += episode_return(task.as_mut(), 100 + seed, controller).unwrap();
            let mut rng = SplitMix64::new(seed);
            random_total += episode_return(task.as_mut(), 100 + seed, |_, a| random_action(&mut rng, a)).unwrap();
        }
        let (s, r) = (scripted_total / episodes as f64, random_total / episodes as f64);
        // "Far above": the scripted return closes most of the gap between random and each task's best.
        let best = match name {
            TaskName::Pendulum | TaskName::PixelPendulum | TaskName::Reacher => 0.0,
            TaskName::Cartpole => 350.0,
            // Each visit is 5 steps on the platform and then at least ~5 steps back from a relocation
            // at least 0.4 away: no policy collects much more than half of the 200 steps.
            TaskName::Watermaze => 100.0,
            TaskName::Gripper | TaskName::PixelReacher | TaskName::External => unreachable!(),
        };
        eprintln!("{name}: scripted {s:.1}, random {r:.1}");
        assert!(s > r + 0.5 * (best - r), "{name}: scripted {s:.1} vs random {r:.1} (best {best})");
    }
}
