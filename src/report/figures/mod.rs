//! The figures of `morphlink plan` and `morphlink sim`: the seed's figures
//! drawn from a plan or a flight log. Unlike the rest of `report`, these know
//! the domain types; `cmd/` only decides where they go.

mod flight;
mod plan;

pub use flight::draw_flight_plots;
pub use plan::draw_plan_plots;
