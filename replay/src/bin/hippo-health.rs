//! `hippo-health`: a gRPC health probe (grpc.health.v1) for hippo's servers, small enough to sit in every
//! container image (it links neither libtorch nor MuJoCo). Exit status 0 when the server answers SERVING,
//! 1 otherwise, with the reason on stderr. Compose health checks run it.

use std::time::Duration;

use clap::Parser;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

#[derive(Debug, Parser)]
#[command(name = "hippo-health", version, about = "Ask a hippo server (replay or learner) whether it is serving")]
struct Cli {
    /// The server's address, e.g. http://127.0.0.1:50051 (a bare host:port gets http://).
    #[arg(default_value = "http://127.0.0.1:50051")]
    addr: String,
    /// The service to ask about ("" is the whole server; e.g. hippo.v1.Replay or hippo.v1.Learner).
    #[arg(long, default_value = "")]
    service: String,
    #[command(flatten)]
    tls: net::flags::ClientTls,
    /// Give up after this many milliseconds.
    #[arg(long, default_value_t = 2000)]
    timeout_ms: u64,
}

#[tokio::main(flavor = "current_thread")]
async fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let url = if cli.addr.contains("://") { cli.addr.clone() } else { format!("http://{}", cli.addr) };
    let timeout = Duration::from_millis(cli.timeout_ms.max(1));
    let check = async {
        let channel = net::endpoint(&url, cli.tls.ca())?
            .connect_timeout(timeout)
            .connect()
            .await
            .map_err(|e| format!("cannot connect to {url}: {e}"))?;
        let reply = HealthClient::new(channel)
            .check(HealthCheckRequest { service: cli.service.clone() })
            .await
            .map_err(|s| format!("{url} answered {:?}: {}", s.code(), s.message()))?;
        Ok::<i32, String>(reply.into_inner().status)
    };
    match tokio::time::timeout(timeout, check).await {
        Ok(Ok(status)) if status == ServingStatus::Serving as i32 => {
            println!("SERVING");
            std::process::ExitCode::SUCCESS
        }
        Ok(Ok(status)) => {
            let name = ServingStatus::try_from(status).map_or_else(|_| status.to_string(), |s| s.as_str_name().into());
            eprintln!("{url}: {name}");
            std::process::ExitCode::FAILURE
        }
        Ok(Err(e)) => {
            eprintln!("{e}");
            std::process::ExitCode::FAILURE
        }
        Err(_) => {
            eprintln!("{url}: no answer within {} ms", timeout.as_millis());
            std::process::ExitCode::FAILURE
        }
    }
}
