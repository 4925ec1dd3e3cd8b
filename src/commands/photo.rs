//! Photogrammetry commands: the printable board and targets (`photo board`).

use std::path::Path;

use crate::error::Result;
use crate::photo::board::{write_board_set, BoardSpec};

/// `hotspot photo board`: the board of `board` (default: the reference's) and its targets
/// as PNGs at `dpi`, with the board file, into `out`.
pub fn board(board: Option<&Path>, dpi: f64, out: &Path) -> Result<String> {
    let spec = board.map(BoardSpec::read).transpose()?.unwrap_or_default();
    write_board_set(&spec, dpi, out)
}
