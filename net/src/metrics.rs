//! Prometheus metrics over plain HTTP: `GET /metrics` answers the registry's OpenMetrics text (from
//! `prometheus-client`), served by axum until a [`CancellationToken`] is cancelled; other paths are 404,
//! other methods 405. The learner and the replay server each serve their own registry this way.

use std::sync::Arc;

use prometheus_client::registry::Registry;
use tokio::net::TcpListener;

use crate::CancellationToken;

/// The content type of OpenMetrics text.
pub const CONTENT_TYPE: &str = "application/openmetrics-text; version=1.0.0; charset=utf-8";

/// Serves `registry` at `GET /metrics` on `listener` until `stop`.
pub async fn serve(listener: TcpListener, registry: Registry, stop: CancellationToken) {
    use axum::http::{StatusCode, header};
    use axum::response::IntoResponse;
    let registry = Arc::new(registry);
    let scrape = move || {
        let registry = Arc::clone(&registry);
        async move {
            let mut body = String::new();
            match prometheus_client::encoding::text::encode(&mut body, &registry) {
                Ok(()) => ([(header::CONTENT_TYPE, CONTENT_TYPE)], body).into_response(),
                Err(_) => StatusCode::INTERNAL_SERVER_ERROR.into_response(),
            }
        }
    };
    let app = axum::Router::new().route("/metrics", axum::routing::get(scrape));
    if let Err(e) = axum::serve(listener, app).with_graceful_shutdown(stop.cancelled_owned()).await {
        tracing::warn!(error = %e, "the metrics server stopped");
    }
}

/// Writes counters and gauges from `(name, help, value)` lists: the body of a `Collector::encode` whose
/// figures are read at each scrape.
pub fn encode_values(
    encoder: &mut prometheus_client::encoding::DescriptorEncoder,
    counters: &[(&str, &str, u64)],
    gauges: &[(&str, &str, f64)],
) -> Result<(), std::fmt::Error> {
    use prometheus_client::encoding::EncodeMetric;
    use prometheus_client::metrics::counter::ConstCounter;
    use prometheus_client::metrics::gauge::ConstGauge;
    for &(name, help, value) in counters {
        let c = ConstCounter::new(value);
        c.encode(encoder.encode_descriptor(name, help, None, c.metric_type())?)?;
    }
    for &(name, help, value) in gauges {
        let g = ConstGauge::new(value);
        g.encode(encoder.encode_descriptor(name, help, None, g.metric_type())?)?;
    }
    Ok(())
}
