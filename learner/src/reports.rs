//! What only `hippo eval` writes, from the greedy episodes of the evaluation protocol
//! ([`crate::eval::greedy_episodes`]): the water maze's paths cut into attempts and their CSVs, a pixel
//! task's frames and scenes, and the per-episode and per-step CSVs.

use contract::Episode;
use policy::rollout::{EpisodeInfo, RolloutError};
use tasks::{self, TaskConfig};

use crate::eval::is_maze;

/// One greedy water-maze episode as the paper's figure 3 draws it.
#[derive(Debug, Clone, PartialEq)]
pub struct MazeTrajectory {
    /// The episode's seed.
    pub seed: u64,
    /// The hidden platform's centre.
    pub platform: [f64; 2],
    /// Positions, one list per attempt (a relocation starts the next one).
    pub attempts: Vec<Vec<[f64; 2]>>,
    /// Steps to the platform on each attempt that reached it, in order (the last attempt may not have).
    pub steps: Vec<usize>,
}

/// Greedy water-maze episodes on `task`, cut into attempts at each relocation (each episode's platform
/// is the one its seed places).
pub fn watermaze_trajectories(
    task: &TaskConfig,
    runs: &[(Episode, EpisodeInfo)],
) -> Result<Vec<MazeTrajectory>, RolloutError> {
    if !is_maze(task) {
        let msg = format!("trajectories are drawn for the water maze only, not {}", task.name);
        return Err(tasks::TaskError::Config(msg).into());
    }
    let out = runs
        .iter()
        .map(|(episode, info)| MazeTrajectory {
            seed: info.seed,
            platform: tasks::watermaze::platform_for_seed(info.seed),
            attempts: split_attempts(&episode.observations, episode.obs_dim, &info.relocations),
            steps: info.attempt_steps.clone(),
        })
        .collect();
    Ok(out)
}

/// The frames a pixel task showed the agent at steps `at` (0: after reset, `t`: after the `t`-th action) of
/// a recorded episode: the first `height * width` entries of each observation, row-major, row 0 at the
/// top, as the policy received them.
pub fn episode_frames(spec: &tasks::TaskSpec, episode: &Episode, at: &[usize]) -> Result<Vec<Vec<f32>>, String> {
    let shape = spec.frame.ok_or_else(|| format!("{} is not a pixel task", spec.name))?;
    let (od, n) = (episode.obs_dim, shape.height * shape.width);
    if od != spec.obs_dim || n > od {
        return Err(format!("the episode's observations ({od} values) are not {}'s", spec.name));
    }
    let len = episode.observations.len() / od - 1;
    at.iter()
        .map(|&t| {
            (t <= len)
                .then(|| episode.observations[t * od..t * od + n].to_vec())
                .ok_or_else(|| format!("step {t} is past the episode's end ({len} steps)"))
        })
        .collect()
}

/// The task's scenes at steps `at` (0: after reset, `t`: after the `t`-th action) of a recorded episode,
/// found by replaying its actions from its seed on a fresh instance of `task`. Every replayed observation
/// is checked against the recorded one, so a picture never shows another episode than the one evaluated.
pub fn episode_scenes(
    task: &TaskConfig,
    episode: &Episode,
    seed: u64,
    at: &[usize],
) -> Result<Vec<tasks::scene::Scene>, RolloutError> {
    let mut env = tasks::make(task)?;
    let fail = |msg: String| RolloutError::Task(tasks::TaskError::Config(msg));
    let (od, ad) = (episode.obs_dim, episode.act_dim);
    if env.spec().obs_dim != od || env.spec().act_dim != ad {
        return Err(fail(format!("the episode's shapes ({od} observations, {ad} actions) are not {}'s", task.name)));
    }
    let len = episode.actions.len() / ad.max(1);
    if let Some(&t) = at.iter().find(|&&t| t > len) {
        return Err(fail(format!("step {t} is past the episode's end ({len} steps)")));
    }
    let mut obs = vec![0.0; od];
    env.reset(seed, &mut obs)?;
    let mut out = Vec::with_capacity(at.len());
    for t in 0..=at.iter().copied().max().unwrap_or(0) {
        if t > 0 {
            env.step(&episode.actions[(t - 1) * ad..t * ad], &mut obs)?;
        }
        if obs[..] != episode.observations[t * od..(t + 1) * od] {
            return Err(fail(format!("replaying seed {seed} diverged from the recorded episode at step {t}")));
        }
        if at.contains(&t) {
            let scene = env.scene().ok_or_else(|| fail(format!("{} draws no scene", task.name)))?;
            // Repeated steps in `at` get one picture each.
            out.extend(std::iter::repeat_n(scene, at.iter().filter(|&&a| a == t).count()));
        }
    }
    Ok(out)
}

/// `--episodes-csv`'s header: one row per evaluation episode.
pub const EPISODES_CSV_HEADER: &str = "episode,seed,steps,return,success,last_reward";

/// The rows of `--episodes-csv`: each episode's index and seed, its steps, return, success (empty for a
/// task judged by return alone) and the reward of its last step, which for the reaching tasks is minus
/// the fingertip's distance to the target at the end (what success is judged on).
pub fn episodes_csv_rows(runs: &[(Episode, EpisodeInfo)]) -> Vec<String> {
    runs.iter()
        .enumerate()
        .map(|(i, (e, info))| {
            let success = info.success.map_or(String::new(), |s| u8::from(s).to_string());
            let last = e.rewards.last().map_or(String::new(), |r| r.to_string());
            format!("{i},{},{},{},{success},{last}", info.seed, e.rewards.len(), e.total_reward())
        })
        .collect()
}

/// `--steps-csv`'s header for observations of `obs_dim` features and actions of `act_dim`.
pub fn steps_csv_header(obs_dim: usize, act_dim: usize) -> String {
    let obs = (0..obs_dim).map(|i| format!(",obs{i}"));
    let act = (0..act_dim).map(|i| format!(",action{i}"));
    format!("episode,seed,step{},reward", obs.chain(act).collect::<String>())
}

/// The rows of `--steps-csv`, one per step of each episode: its index and seed, the step, the observation
/// the policy read, the action it took and the reward, each value written so that it reads back exactly
/// (the shortest decimal of the `f32`). A policy exported elsewhere can be held to these actions.
pub fn steps_csv_rows(runs: &[(Episode, EpisodeInfo)]) -> Vec<String> {
    let mut rows = Vec::new();
    for (i, (e, info)) in runs.iter().enumerate() {
        for t in 0..e.len() {
            let obs = e.observations[t * e.obs_dim..][..e.obs_dim].iter();
            let act = e.actions[t * e.act_dim..][..e.act_dim].iter();
            let values: String = obs.chain(act).map(|v| format!(",{v}")).collect();
            rows.push(format!("{i},{},{t}{values},{}", info.seed, e.rewards[t]));
        }
    }
    rows
}

/// `--attempts-csv`'s header: one row per attempt of each episode of [`watermaze_trajectories`].
pub const ATTEMPTS_CSV_HEADER: &str = "episode,seed,platform_x,platform_y,attempt,start_x,start_y,start_distance,straight_steps,steps,after_x,after_y,\
     heading_error";

/// `heading_error` compares the platform's direction with the displacement over this many steps.
pub const HEADING_STEPS: usize = 3;

/// The rows of `--attempts-csv`, one per attempt: the episode's platform; where the attempt started and
/// how far that is from the platform's edge (what a straight path must cover), and the fewest steps that
/// cover it ([`straight_line_steps`]); its steps to the platform
/// (empty where the episode ended first); where it was [`HEADING_STEPS`] steps later, and the heading
/// error: the angle in degrees, 0 to 180, between that displacement and the direction of the platform's
/// centre (both empty where the attempt is shorter). Set against the oracle's ~9 steps per attempt and
/// against the heading error towards other episodes' platforms, they tell a return from memory from a
/// search (`scripts/watermaze_attempts.py`).
pub fn attempts_csv_rows(paths: &[MazeTrajectory]) -> Vec<String> {
    let mut rows = Vec::new();
    for (i, p) in paths.iter().enumerate() {
        for (k, points) in p.attempts.iter().enumerate() {
            let Some(&[x, y]) = points.first() else { continue };
            let edge = ((x - p.platform[0]).hypot(y - p.platform[1]) - tasks::watermaze::PLATFORM_RADIUS).max(0.0);
            let steps = p.steps.get(k).map(usize::to_string).unwrap_or_default();
            let (seed, [px, py]) = (p.seed, p.platform);
            let straight = straight_line_steps([x, y], p.platform);
            // The angle between where the first HEADING_STEPS steps went and where the platform lies.
            let heading = points.get(HEADING_STEPS).map_or(",,".into(), |&[hx, hy]| {
                let turn = (hy - y).atan2(hx - x) - (py - y).atan2(px - x);
                format!("{hx:.4},{hy:.4},{:.1}", turn.sin().atan2(turn.cos()).abs().to_degrees())
            });
            let attempt = k + 1;
            rows.push(format!(
                "{i},{seed},{px:.4},{py:.4},{attempt},{x:.4},{y:.4},{edge:.4},{straight},{steps},{heading}"
            ));
        }
    }
    rows
}

/// The header of `hippo eval --trajectories-csv`: one row per position of each attempt.
pub const TRAJECTORIES_CSV_HEADER: &str = "episode,seed,platform_x,platform_y,attempt,step,x,y";

/// `paths` as rows under [`TRAJECTORIES_CSV_HEADER`], so `hippo plot-trajectories` redraws them without
/// the run's checkpoint.
pub fn trajectories_csv_rows(paths: &[MazeTrajectory]) -> Vec<String> {
    let mut rows = Vec::new();
    for (i, p) in paths.iter().enumerate() {
        let (seed, [px, py]) = (p.seed, p.platform);
        for (k, points) in p.attempts.iter().enumerate() {
            for (t, [x, y]) in points.iter().enumerate() {
                rows.push(format!("{i},{seed},{px:.5},{py:.5},{},{t},{x:.5},{y:.5}", k + 1));
            }
        }
    }
    rows
}

/// Reads a file written from [`trajectories_csv_rows`] back into its episodes, in order. The steps to
/// the platform are not in the file: each attempt but the last reached it, after its length less one.
pub fn read_trajectories_csv(path: &std::path::Path) -> anyhow::Result<Vec<MazeTrajectory>> {
    use anyhow::{Context, bail};
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    match lines.next() {
        Some((_, h)) if h.trim() == TRAJECTORIES_CSV_HEADER => {}
        _ => bail!("{}: not a trajectories CSV (its first line must be {TRAJECTORIES_CSV_HEADER})", path.display()),
    }
    let mut out: Vec<(usize, MazeTrajectory)> = Vec::new();
    for (i, line) in lines {
        let at = || format!("{}:{}", path.display(), i + 1);
        let cols: Vec<&str> = line.split(',').collect();
        if cols.len() != 8 {
            bail!("{}: expected 8 columns, found {}", at(), cols.len());
        }
        let int =
            |k: usize| cols[k].parse::<u64>().with_context(|| format!("{}: column {} is not a count", at(), k + 1));
        let num =
            |k: usize| cols[k].parse::<f64>().with_context(|| format!("{}: column {} is not a number", at(), k + 1));
        let (episode, attempt, point) = (int(0)? as usize, int(4)? as usize, [num(6)?, num(7)?]);
        if out.last().is_none_or(|(e, _)| *e != episode) {
            out.push((
                episode,
                MazeTrajectory { seed: int(1)?, platform: [num(2)?, num(3)?], attempts: vec![], steps: vec![] },
            ));
        }
        let Some((_, p)) = out.last_mut() else { unreachable!("an episode was pushed above") };
        if attempt == 0 || attempt > p.attempts.len() + 1 {
            bail!("{}: attempt {attempt} does not follow attempt {}", at(), p.attempts.len());
        }
        if attempt > p.attempts.len() {
            p.attempts.push(Vec::new());
        }
        p.attempts[attempt - 1].push(point);
    }
    Ok(out
        .into_iter()
        .map(|(_, mut p)| {
            let n = p.attempts.len().saturating_sub(1);
            p.steps = p.attempts[..n].iter().map(|a| a.len().saturating_sub(1)).collect();
            p
        })
        .collect())
}

/// The fewest water-maze steps from rest at `start` to the edge of the platform centred at `platform`: full
/// acceleration on the straight line to the centre, stepped as the task steps. Actions are clipped per axis,
/// so full acceleration along a direction at angle `phi` is `MAX_ACCEL / max(|cos phi|, |sin phi|)` (up to
/// `sqrt 2` times more on a diagonal).
pub fn straight_line_steps(start: [f64; 2], platform: [f64; 2]) -> usize {
    use tasks::watermaze::{DRAG, DT, MAX_ACCEL, PLATFORM_RADIUS};
    let (dx, dy) = (platform[0] - start[0], platform[1] - start[1]);
    let distance = dx.hypot(dy) - PLATFORM_RADIUS;
    let phi = dy.atan2(dx);
    let accel = MAX_ACCEL / phi.cos().abs().max(phi.sin().abs());
    let (mut p, mut v, mut n) = (0.0, 0.0, 0);
    while p < distance {
        v += (accel - DRAG * v) * DT;
        p += v * DT;
        n += 1;
    }
    n
}

/// The positions (the first two entries of each observation) of an episode, cut before each observation
/// index in `relocations` (that observation already shows the new place).
fn split_attempts(observations: &[f32], obs_dim: usize, relocations: &[usize]) -> Vec<Vec<[f64; 2]>> {
    let points: Vec<[f64; 2]> =
        observations.chunks_exact(obs_dim).map(|o| [f64::from(o[0]), f64::from(o[1])]).collect();
    let mut attempts = Vec::with_capacity(relocations.len() + 1);
    let mut start = 0;
    for &cut in relocations.iter().chain(std::iter::once(&points.len())) {
        let cut = cut.clamp(start, points.len());
        attempts.push(points[start..cut].to_vec());
        start = cut;
    }
    attempts
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::{EVAL_SEED_BASE, TEST_SEED_BASE, greedy_episodes};
    use std::sync::Arc;

    #[test]
    fn water_maze_paths_are_cut_at_each_relocation() {
        // Five observations of [x, y, flag]; relocated after steps 2 and 4.
        let obs: Vec<f32> = (0..5).flat_map(|t| [t as f32, -(t as f32), 0.0]).collect();
        let attempts = split_attempts(&obs, 3, &[2, 4]);
        assert_eq!(attempts, vec![vec![[0.0, 0.0], [1.0, -1.0]], vec![[2.0, -2.0], [3.0, -3.0]], vec![[4.0, -4.0]]]);
        assert_eq!(split_attempts(&obs, 3, &[]).len(), 1);
        // A real greedy episode: every observation lands in exactly one attempt, and the drawing is written.
        let task = TaskConfig::new(tasks::TaskName::Watermaze);
        let arch = crate::nets::NetConfig::default()
            .actor_arch(tasks::make(&task).unwrap().spec(), contract::OutputKind::Deterministic);
        let snap = Arc::new(policy::bench::random_snapshot(arch, 3));
        let runs = greedy_episodes(tasks::make(&task).unwrap(), &snap, 2, EVAL_SEED_BASE).unwrap();
        let paths = watermaze_trajectories(&task, &runs).unwrap();
        assert_eq!(paths.len(), 2);
        for p in &paths {
            assert_eq!(p.attempts.iter().map(Vec::len).sum::<usize>(), tasks::watermaze::HORIZON + 1);
            assert!(p.platform[0].hypot(p.platform[1]) <= 0.8);
        }
        let png = std::env::temp_dir().join(format!("hippo-maze-{}.png", std::process::id()));
        crate::plot::maze_trajectories(&png, "test", &paths).unwrap();
        assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"));
        std::fs::remove_file(&png).unwrap();
        let pendulum = TaskConfig::new(tasks::TaskName::Pendulum);
        let err = watermaze_trajectories(&pendulum, &runs).unwrap_err().to_string();
        assert!(err.contains("water maze only"), "{err}");
    }

    #[test]
    fn scenes_replay_the_recorded_episode_and_refuse_another() {
        let task = TaskConfig::new(tasks::TaskName::Reacher);
        let arch = crate::nets::NetConfig::default()
            .actor_arch(tasks::make(&task).unwrap().spec(), contract::OutputKind::Deterministic);
        let snap = Arc::new(policy::bench::random_snapshot(arch, 5));
        let runs = greedy_episodes(tasks::make(&task).unwrap(), &snap, 1, TEST_SEED_BASE).unwrap();
        let (episode, info) = &runs[0];
        let scenes = episode_scenes(&task, episode, info.seed, &[0, 40, 80]).unwrap();
        assert_eq!(scenes.len(), 3);
        // The arm moved, and the target is seen only in the first picture.
        assert_ne!(scenes[0].shapes, scenes[2].shapes);
        let roles: Vec<_> = scenes.iter().map(|s| s.shapes[0].role).collect();
        assert_eq!(roles, [tasks::scene::Role::Goal, tasks::scene::Role::GoalUnseen, tasks::scene::Role::GoalUnseen]);
        let png = std::env::temp_dir().join(format!("hippo-frames-{}.png", std::process::id()));
        let frames: Vec<_> = ["t = 0", "t = 40", "t = 80"].map(String::from).into_iter().zip(scenes).collect();
        crate::plot::frame_strip(&png, "reacher", &frames, 3).unwrap();
        assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"));
        std::fs::remove_file(&png).unwrap();
        let err = episode_scenes(&task, episode, info.seed + 1, &[5]).unwrap_err().to_string();
        assert!(err.contains("diverged from the recorded episode at step 0"), "{err}");
        let err = episode_scenes(&task, episode, info.seed, &[81]).unwrap_err().to_string();
        assert!(err.contains("past the episode's end"), "{err}");
        let maze = TaskConfig::new(tasks::TaskName::Watermaze);
        assert!(episode_scenes(&maze, episode, info.seed, &[0]).unwrap_err().to_string().contains("shapes"));
    }

    #[test]
    fn a_pixel_episode_s_frames_are_its_observations_and_show_the_cue_first() {
        let task = TaskConfig::new(tasks::TaskName::PixelReacher);
        let spec = tasks::make(&task).unwrap().spec().clone();
        let arch = crate::nets::NetConfig::default().actor_arch(&spec, contract::OutputKind::Deterministic);
        let snap = Arc::new(policy::bench::random_snapshot(arch, 5));
        let runs = greedy_episodes(tasks::make(&task).unwrap(), &snap, 1, TEST_SEED_BASE).unwrap();
        let episode = &runs[0].0;
        let frames = episode_frames(&spec, episode, &[0, 2, 40]).unwrap();
        let shape = spec.frame.unwrap();
        assert!(frames.iter().all(|f| f.len() == shape.height * shape.width));
        assert_eq!(frames[1][..], episode.observations[2 * spec.obs_dim..2 * spec.obs_dim + frames[1].len()]);
        // The target disc (grey 0.6) is in the first frames only.
        assert!(frames[0].contains(&0.6) && frames[1].contains(&0.6) && !frames[2].contains(&0.6));
        let png = std::env::temp_dir().join(format!("hippo-pixels-{}.png", std::process::id()));
        let labelled: Vec<_> = ["t = 0", "t = 2", "t = 40"].map(String::from).into_iter().zip(frames).collect();
        crate::plot::pixel_strip(&png, "pixel reacher", shape, &labelled, 3).unwrap();
        assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"));
        std::fs::remove_file(&png).unwrap();
        let len = episode.rewards.len();
        assert!(episode_frames(&spec, episode, &[len + 1]).unwrap_err().contains("past the episode's end"));
        let pendulum = tasks::make(&TaskConfig::new(tasks::TaskName::Pendulum)).unwrap().spec().clone();
        assert!(episode_frames(&pendulum, episode, &[0]).unwrap_err().contains("not a pixel task"));
    }

    #[test]
    fn the_attempts_csv_lists_every_attempt_with_its_start_distance_and_steps() {
        let path = |seed| MazeTrajectory {
            seed,
            platform: [0.1, 0.0],
            attempts: vec![
                vec![[0.6, 0.0], [0.5, 0.0], [0.4, 0.0], [0.3, 0.0]],
                vec![[0.1, -0.9]],
                vec![[-0.2, 0.4], [-0.2, 0.5], [-0.2, 0.6], [-0.2, 0.7]],
            ],
            steps: vec![7, 12],
        };
        let seed = EVAL_SEED_BASE + 1;
        let rows = attempts_csv_rows(&[path(EVAL_SEED_BASE), path(seed)]);
        assert_eq!(rows.len(), 6);
        assert_eq!(rows[0], format!("0,{EVAL_SEED_BASE},0.1000,0.0000,1,0.6000,0.0000,0.3000,6,7,0.3000,0.0000,0.0"));
        assert_eq!(rows[4], format!("1,{seed},0.1000,0.0000,2,0.1000,-0.9000,0.7000,9,12,,,"));
        // The third attempt never reached the platform: no steps. It went up, the platform lies down
        // and to the right at (0.3, -0.4): 90 + atan(4/3) degrees off.
        assert_eq!(rows[5], format!("1,{seed},0.1000,0.0000,3,-0.2000,0.4000,0.3000,5,,-0.2000,0.7000,143.1"));
        assert!(rows.iter().all(|r| r.split(',').count() == ATTEMPTS_CSV_HEADER.split(',').count()));
        // Per-axis clipping makes a diagonal faster than an axis at the same distance.
        let d = 0.8 / 2f64.sqrt();
        assert!(straight_line_steps([0.0, 0.0], [d, d]) < straight_line_steps([0.0, 0.0], [0.8, 0.0]));
    }

    #[test]
    fn the_episodes_csv_has_a_row_per_episode_with_its_last_reward() {
        let episode = |rewards: Vec<f32>| Episode {
            actor_id: 0,
            seq: 0,
            policy_version: 0,
            obs_dim: 1,
            act_dim: 1,
            observations: (0..=rewards.len()).map(|i| 0.1 + i as f32 / 3.0).collect(),
            actions: vec![0.0; rewards.len()],
            rewards,
            terminated: false,
            truncated: true,
        };
        let runs = [
            (episode(vec![-0.5, -0.25]), EpisodeInfo { seed: 7, success: Some(true), ..EpisodeInfo::default() }),
            (episode(vec![1.0]), EpisodeInfo { seed: 8, success: None, ..EpisodeInfo::default() }),
        ];
        let rows = episodes_csv_rows(&runs);
        assert_eq!(rows, ["0,7,2,-0.75,1,-0.25", "1,8,1,1,,1"]);
        assert_eq!(EPISODES_CSV_HEADER.split(',').count(), rows[0].split(',').count());
        let steps = steps_csv_rows(&runs);
        assert_eq!(steps.len(), runs.iter().map(|(e, _)| e.len()).sum::<usize>());
        let (e, _) = &runs[0];
        let header = steps_csv_header(e.obs_dim, e.act_dim);
        assert_eq!(header.split(',').count(), steps[0].split(',').count());
        // Values read back as the very f32 the episode holds.
        for (t, row) in steps[..2].iter().enumerate() {
            let obs: f32 = row.split(',').nth(3).unwrap().parse().unwrap();
            assert_eq!(obs.to_bits(), e.observations[t].to_bits());
        }
    }

    #[test]
    fn a_trajectories_csv_reads_back_as_the_episodes_it_was_written_from() {
        let path = |seed, x: f64| MazeTrajectory {
            seed,
            platform: [0.1, -0.25],
            attempts: vec![vec![[x, 0.0], [0.5, 0.125]], vec![[0.1, -0.875]], vec![[-0.25, 0.5], [-0.25, 0.625]]],
            steps: vec![1, 0],
        };
        let paths = [path(EVAL_SEED_BASE, 0.75), path(EVAL_SEED_BASE + 1, -0.5)];
        let dir = std::env::temp_dir().join(format!("hippo-traj-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("t.csv");
        let text = std::iter::once(TRAJECTORIES_CSV_HEADER.to_string()).chain(trajectories_csv_rows(&paths));
        std::fs::write(&file, text.collect::<Vec<_>>().join("\n")).unwrap();
        let back = read_trajectories_csv(&file).unwrap();
        assert_eq!(back.len(), 2);
        for (a, b) in paths.iter().zip(&back) {
            assert_eq!((a.seed, a.platform, &a.attempts, &a.steps), (b.seed, b.platform, &b.attempts, &b.steps));
        }
        // A file of another layout, or an attempt out of order, is refused with its line.
        std::fs::write(&file, "episode,seed\n0,1\n").unwrap();
        assert!(read_trajectories_csv(&file).unwrap_err().to_string().contains("not a trajectories CSV"));
        std::fs::write(&file, format!("{TRAJECTORIES_CSV_HEADER}\n0,1,0,0,2,0,0.1,0.2\n")).unwrap();
        let err = read_trajectories_csv(&file).unwrap_err().to_string();
        assert!(err.contains("t.csv:2") && err.contains("attempt 2"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
