//! R2R-CE episode files (`{split}.json.gz`, `{split}_gt.json.gz`) in the exact layout and
//! schema of `R2R_VLNCE_v1-2_preprocessed`, with validation that names the file, the episode
//! and the field of every problem.

pub mod error;
pub mod r2r;
pub mod reverie_ce;
pub mod vocab;

pub use error::DataError;
pub use r2r::{
    check_gt_matches, read_gt, read_split, split_paths, write_gt, write_split, Dataset, GtFile,
    SplitFile,
};
pub use reverie_ce::{read_reverie_ce_gt, read_reverie_ce_split, ReverieCeSplit};
pub use vocab::Vocab;
