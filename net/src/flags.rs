//! The TLS flags every binary shares, as clap argument groups that also serialise into the settings
//! layers ([`crate::settings::layered`]) under the names the config files use: a server's certificate
//! and key, a client's CA certificate.

use std::path::{Path, PathBuf};

use serde::Serialize;

/// A gRPC server's TLS: `--tls-cert` and `--tls-key` (both or neither; [`crate::tls_pair`] checks).
#[derive(Debug, Clone, Default, clap::Args, Serialize)]
pub struct ServerTls {
    /// Serve gRPC over TLS with this certificate (PEM; with --tls-key) (HIPPO_TLS_CERT).
    #[arg(long, env = "HIPPO_TLS_CERT")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tls_cert: Option<PathBuf>,
    /// The TLS certificate's private key (PEM) (HIPPO_TLS_KEY).
    #[arg(long, env = "HIPPO_TLS_KEY")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tls_key: Option<PathBuf>,
}

/// A gRPC client's TLS: `--tls-ca`, the certificate that `https://` URLs are checked against.
#[derive(Debug, Clone, Default, clap::Args, Serialize)]
pub struct ClientTls {
    /// CA certificate (PEM) that https:// URLs are checked against (HIPPO_TLS_CA).
    #[arg(long, env = "HIPPO_TLS_CA")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tls_ca: Option<PathBuf>,
}

impl ClientTls {
    pub fn ca(&self) -> Option<&Path> {
        self.tls_ca.as_deref()
    }
}
