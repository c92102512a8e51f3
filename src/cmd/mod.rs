//! One module per subcommand of the `morphlink` binary.

pub mod demo;
pub mod plan;
pub mod serve;
pub mod sim;
