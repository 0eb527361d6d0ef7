//! A learner that trains an environment it cannot step: its config names an `[episode]` shape instead of a
//! `[task]`. Real processes on loopback: a replay server, the learner, and an actor whose episodes have
//! that shape; this test stands in for an actor that evaluates (`actor::evaluate` does the same, and
//! `python/tests/test_actor.py` runs it through `hippo.Actor`). The evaluation the learner records is the
//! mean of the returns the actors reported, computed here on the same snapshot and seeds; bad reports are
//! refused and keep nothing; the front doors that would step the environment refuse the config.

use std::sync::Arc;
use std::time::Duration;

use contract::PolicySnapshot;
use policy::rollout::{Mode, NoiseConfig, Runner};
use proto::v1::learner_client::LearnerClient;
use proto::v1::{EvalResultsRequest, EvaluatedEpisode, EvaluationReport, StatusRequest, TakeEvaluationRequest};
use tests::{Proc, binary, eventually, temp_dir};
use tonic::Request;
use tonic::transport::Channel;

const TOKEN: &str = "shape-token";
const ENV: [(&str, &str); 2] = [("HIPPO_TOKEN", TOKEN), ("RUST_LOG", "warn")];

/// The pendulum's sizes, under a name of the environment's own: the actor below steps hippo's pendulum,
/// which the learner never builds. The agent is the tiny one of `tests::TINY_PENDULUM_AGENT`.
const EPISODE: &str = r#"
[episode]
name = "pendulum-shaped"
obs_dim = 2
act_dim = 1
horizon = 200
"#;

const RUN: &str = r#"
[run]
batch_episodes = 4
publish_every_updates = 5
torch_threads = 1
eval_every_env_steps = 600
eval_episodes = 6
checkpoint_every_env_steps = 100000
"#;

fn with_token<T>(message: T, token: &str) -> Request<T> {
    let mut r = Request::new(message);
    r.metadata_mut().insert("authorization", format!("Bearer {token}").parse().unwrap());
    r
}

/// Greedy returns of `snapshot` on hippo's pendulum from each seed: what an actor stepping it reports.
fn greedy_returns(snapshot: &PolicySnapshot, seeds: &[u64]) -> Vec<f64> {
    let task = tasks::make(&tasks::TaskConfig::new(tasks::TaskName::Pendulum)).unwrap();
    let mut runner = Runner::new(task, NoiseConfig::None, 99, 0);
    runner.set_policy(&Arc::new(snapshot.clone())).unwrap();
    seeds.iter().map(|&s| runner.run_episode(s, Mode::Greedy).unwrap().0.total_reward()).collect()
}

fn reported(seeds: &[u64], returns: &[f64]) -> Vec<EvaluatedEpisode> {
    seeds
        .iter()
        .zip(returns)
        .map(|(&seed, &r)| EvaluatedEpisode { seed, r#return: r, steps: 200, success: None, terminated: false })
        .collect()
}

#[tokio::test]
async fn a_learner_of_an_episode_shape_records_the_evaluations_its_actors_report() {
    let dir = temp_dir("episode-shape");
    let replay = Proc::start(
        &binary("replay", "hippo-replay"),
        &["--listen", "127.0.0.1:0", "--data-dir", dir.join("replay").to_str().unwrap(), "--min-episodes", "2"],
        &ENV,
    );
    let cfg = dir.join("learner.toml");
    let agent = tests::TINY_PENDULUM_AGENT.replace("[task]\nname = \"pendulum\"\n", EPISODE);
    assert!(agent.contains("[episode]"), "the tiny agent's [task] table is replaced");
    std::fs::write(&cfg, format!("{agent}{RUN}")).unwrap();
    let run_dir = dir.join("run");
    let learner_args = [
        "--config",
        cfg.to_str().unwrap(),
        "--run-dir",
        run_dir.to_str().unwrap(),
        "--replay",
        &replay.url(),
        "--listen",
        "127.0.0.1:0",
        "--metrics-listen",
        "127.0.0.1:0",
        "--device",
        "cpu",
    ];
    let learner = Proc::start(&binary("learner", "hippo-learner"), &learner_args, &ENV);
    let url = learner.url();
    let actor_args =
        ["run", "--task", "pendulum", "--replay", &replay.url(), "--learner", &url, "--warmup-episodes", "1"];
    let _actor = Proc::spawn(&binary("actor", "hippo-actor"), &actor_args, &ENV);
    let mut c: LearnerClient<Channel> = LearnerClient::connect(url.clone()).await.unwrap();
    let status = c.status(StatusRequest {}).await.unwrap().into_inner();
    assert_eq!(status.task, "pendulum-shaped");

    // Evaluation work is the write token's.
    let no_token = c.take_evaluation(TakeEvaluationRequest { actor_id: 1, max_episodes: 4 }).await.unwrap_err();
    assert_eq!(no_token.code(), tonic::Code::Unauthenticated);
    // Once replay has taken in 600 steps an evaluation opens: the snapshot and the first seeds.
    let work = eventually("an evaluation open for the actors", Duration::from_secs(180), || {
        let mut c = c.clone();
        async move {
            let take = with_token(TakeEvaluationRequest { actor_id: 1, max_episodes: 4 }, TOKEN);
            let w = c.take_evaluation(take).await.ok()?.into_inner();
            w.snapshot.is_some().then_some(w)
        }
    })
    .await;
    assert_eq!(work.seeds.len(), 4);
    assert!(work.seeds.iter().all(|&s| s >= policy::rollout::EVAL_SEED_BASE), "evaluation seeds: {:?}", work.seeds);
    let snapshot = PolicySnapshot::try_from(work.snapshot.clone().unwrap()).unwrap();
    // The other two seeds go to the next actor that asks.
    let rest = c
        .take_evaluation(with_token(TakeEvaluationRequest { actor_id: 2, max_episodes: 0 }, TOKEN))
        .await
        .unwrap()
        .into_inner();
    assert_eq!((rest.evaluation, rest.seeds.len()), (work.evaluation, 2));

    // Bad reports are refused whole.
    let returns = greedy_returns(&snapshot, &work.seeds);
    let mut nan = reported(&work.seeds, &returns);
    nan[1].r#return = f64::NAN;
    for (bad, code) in [
        (nan, tonic::Code::InvalidArgument),
        (reported(&[7], &[-1.0]), tonic::Code::InvalidArgument),
        (
            vec![EvaluatedEpisode { steps: 201, ..reported(&work.seeds[..1], &returns[..1])[0] }],
            tonic::Code::InvalidArgument,
        ),
    ] {
        let report = EvaluationReport { actor_id: 1, evaluation: work.evaluation, episodes: bad };
        let err = c.report_evaluation(with_token(report, TOKEN)).await.unwrap_err();
        assert_eq!(err.code(), code, "{err:?}");
    }
    let wrong =
        EvaluationReport { actor_id: 1, evaluation: work.evaluation, episodes: reported(&work.seeds, &returns) };
    let err = c.report_evaluation(with_token(wrong, "not-the-token")).await.unwrap_err();
    assert_eq!(err.code(), tonic::Code::Unauthenticated);
    let late = EvaluationReport { actor_id: 1, evaluation: work.evaluation + 1, episodes: vec![] };
    assert_eq!(c.report_evaluation(with_token(late, TOKEN)).await.unwrap_err().code(), tonic::Code::FailedPrecondition);

    // The two actors' reports complete it.
    let first =
        EvaluationReport { actor_id: 1, evaluation: work.evaluation, episodes: reported(&work.seeds, &returns) };
    let reply = c.report_evaluation(with_token(first, TOKEN)).await.unwrap().into_inner();
    assert_eq!((reply.accepted, reply.outstanding), (4, 2));
    let rest_returns = greedy_returns(&snapshot, &rest.seeds);
    let second =
        EvaluationReport { actor_id: 2, evaluation: work.evaluation, episodes: reported(&rest.seeds, &rest_returns) };
    let reply = c.report_evaluation(with_token(second, TOKEN)).await.unwrap().into_inner();
    assert_eq!((reply.accepted, reply.outstanding), (2, 0));

    let all: Vec<f64> = returns.iter().chain(&rest_returns).copied().collect();
    let mean = all.iter().sum::<f64>() / all.len() as f64;
    let result = eventually("the evaluation recorded", Duration::from_secs(30), || {
        let mut c = c.clone();
        async move { c.eval_results(EvalResultsRequest {}).await.ok()?.into_inner().results.into_iter().next() }
    })
    .await;
    assert_eq!((result.episodes, result.policy_version), (6, snapshot.version));
    assert!((result.return_mean - mean).abs() < 1e-9, "recorded {} for the reported mean {mean}", result.return_mean);
    assert!(result.env_steps >= 600 && result.success_rate.is_none());
    let csv = std::fs::read_to_string(run_dir.join("eval.csv")).unwrap();
    assert_eq!(csv.lines().count(), 2, "a header and one row:\n{csv}");
    assert!(run_dir.join("learning_curve.png").exists());

    // What would step the environment refuses the config, and says why.
    let hippo = binary("cli", "hippo");
    let train = std::process::Command::new(&hippo)
        .args(["train", "--config", cfg.to_str().unwrap(), "--run-dir", dir.join("embedded").to_str().unwrap()])
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&train.stderr);
    assert!(!train.status.success() && said.contains("hippo train steps a built-in task"), "{said}");
    let eval = std::process::Command::new(&hippo).args(["eval", run_dir.to_str().unwrap()]).output().unwrap();
    let said = String::from_utf8_lossy(&eval.stderr);
    assert!(!eval.status.success() && said.contains("[episode] pendulum-shaped"), "{said}");
}
