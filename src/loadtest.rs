//! `adaspace loadtest`: drives a running server and reports throughput and latency.
