//! adaspace-lab: the experiments run with the reference agent (`adaspace-agent`), their
//! tables and figures. The agent is a library this crate uses; nothing here is needed to
//! train or evaluate an agent.
//!
//! - [`experiment`]: the thesis's uniform-vs-adaptive evaluation (5.2.1), tables and figures,
//!   and the reports over the composites' episodes;
//! - [`multicart`]: n cart-poles under one n-D action;
//! - [`multi`]: that task solved by a composite of trained 1-D agents on several sets;
//! - [`multi_train`]: the composite trained in the n-D task, adapting during training or not;
//! - [`learning_curve`]: the learning-curve figure of `adaspace-agent train` runs;
//! - [`error`]: the one error type of all of these.

pub mod error;
pub mod experiment;
pub mod learning_curve;
pub mod multi;
pub mod multi_train;
pub mod multicart;

pub use error::LabError;
