//! hippo's wire contract, generated from `proto/hippo.proto`. This crate alone knows wire types:
//! [`v1`] holds the messages and services, [`convert`] their conversions to and from the domain types of
//! `contract` (episodes and policy snapshots).

pub mod convert;

#[allow(clippy::all, missing_debug_implementations)]
pub mod v1 {
    tonic::include_proto!("hippo.v1");

    /// The encoded file descriptor set, for gRPC reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("hippo_descriptor");
}
