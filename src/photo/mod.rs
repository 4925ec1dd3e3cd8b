//! Photogrammetry of the raft: the ArUco dictionary of the reference's targets and the
//! printable calibration board and targets. (Detection, calibration and pose come next;
//! see the closing notes of the photogrammetry issue.)

pub mod board;
pub mod dictionary;
