//! One module per subcommand of the `morphlink` binary.

pub mod plan;
pub mod sim;
pub mod serve;
