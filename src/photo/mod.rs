//! Photogrammetry of the raft, as the paper measured it: the ArUco dictionary (data), the
//! printable ChArUco board and targets, marker and corner detection with subpixel
//! refinement, camera calibration, target poses, and raft positions from photographs.

pub mod board;
pub mod bundle;
pub mod calibrate;
pub mod camera;
pub mod capture_time;
pub mod charuco;
pub mod detect;
pub mod dictionary;
pub mod figures;
pub mod geometry;
pub mod measure;
pub mod overlay;
pub mod pose;
pub mod raster;
pub mod refine;
