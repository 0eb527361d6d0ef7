//! `hippo-actor tasks` and `hippo-actor demo`: the task suite, listed and demonstrated.

use anyhow::Result;
use clap::Args;
use tasks::rng::SplitMix64;
use tasks::scripted::{self, episode_return, random_action};
use tasks::{self, TaskConfig, TaskName};

use crate::select::Select;

/// The flags of `hippo-actor demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    #[command(flatten)]
    select: Select,
    /// Episodes per task and policy.
    #[arg(long, default_value_t = 10)]
    episodes: u64,
}

/// Each task's sizes, horizon and control step.
pub fn tasks() -> Result<()> {
    println!("{:<16} {:>8} {:>8} {:>8} {:>8} {:>9}", "task", "obs", "obs full", "actions", "horizon", "dt (s)");
    for name in TaskName::ALL {
        let partial = tasks::make(&TaskConfig::new(name))?;
        let full = tasks::make(&TaskConfig::new(name).full(true))?;
        let s = partial.spec();
        println!(
            "{:<16} {:>8} {:>8} {:>8} {:>8} {:>9}",
            name.as_str(),
            s.obs_dim,
            full.spec().obs_dim,
            s.act_dim,
            s.horizon,
            s.control_dt
        );
    }
    Ok(())
}

/// Mean returns of random actions and of the scripted controllers.
pub fn demo(args: DemoArgs) -> Result<()> {
    let DemoArgs { select, episodes } = args;
    println!("mean return over {episodes} episodes (seeds 0..{episodes}); scripted controllers read the full variant");
    println!("{:<16} {:>14} {:>14} {:>16}", "task", "random", "scripted", "scripted success");
    for config in select.configs()? {
        let name = config.validate()?;
        let mut task = tasks::make(&config)?;
        let mut rng = SplitMix64::new(0);
        let mut random = 0.0;
        for seed in 0..episodes {
            random += episode_return(task.as_mut(), seed, |_, a| random_action(&mut rng, a))?;
        }
        let (scripted, success) = match scripted::controller(name) {
            Some(controller) => {
                let mut full = tasks::make(&config.clone().full(true))?;
                let (mut total, mut wins) = (0.0, 0);
                for seed in 0..episodes {
                    total += episode_return(full.as_mut(), seed, controller)?;
                    wins += u64::from(full.success() == Some(true));
                }
                (format!("{:.1}", total / episodes as f64), format!("{wins}/{episodes}"))
            }
            None => ("-".into(), "-".into()),
        };
        println!("{:<16} {:>14.1} {:>14} {:>16}", name.as_str(), random / episodes as f64, scripted, success);
    }
    Ok(())
}
