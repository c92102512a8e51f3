//! What a run leaves behind for a person: CSV tables, `summary.json`, PNG
//! plots and an HTML page. Nothing here but `figures` knows about planning or
//! control; callers hand in named columns and series.

pub mod csv;
pub mod figures;
pub mod html;
pub mod plot;

pub use csv::CsvTable;
pub use plot::{Panel, PlotError, Series, Series3, SeriesKind};
