//! adaspace-agent: the bundled reference agent and simulators (being built).
fn main() {}
