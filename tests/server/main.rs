//! Integration tests of `adaspace serve`: the built binary, spawned on loopback TCP with
//! ephemeral ports and a temporary data directory, driven through the generated client
//! (and, for `/metrics`, raw HTTP; `unix_socket` adds a Unix-domain socket). One test
//! binary; `harness` is what every file shares.

mod harness;

mod adaptation;
mod cluster;
mod concurrency;
mod disconnects;
mod discovery;
mod drains;
mod durability;
mod errors;
mod export_buffer;
mod faults;
mod high_dims;
mod idle_ttl;
mod import_checks;
mod lifecycle;
mod loadtest;
mod messages;
mod metrics;
mod metrics_flood;
mod move_faults;
mod moves;
mod ops_commands;
mod refinement;
mod replicas;
mod routing_fields;
mod safe_adaptation;
mod schedule;
mod security;
mod shutdown;
mod store_faults;
mod unix_socket;
