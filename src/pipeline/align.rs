//! `hotspot align`: one or several reductions' fits solved against an alignment model, the
//! solution written as `alignment.json`, `alignment.md` and `alignment.png` (with the
//! sensitivities cached beside them for the next solve).

use std::path::{Path, PathBuf};

use crate::align::{read_reductions, solve_reductions, Model, Solution, SENSITIVITY_CACHE};
use crate::error::{Error, Result};
use crate::publish::alignment::{plot_solution, write_markdown};
use crate::publish::summary::Summary;
use crate::reduce::products::ReductionPaths;

/// Where an alignment's files go.
pub struct AlignmentFiles {
    pub json: PathBuf,
    pub markdown: PathBuf,
    pub figure: PathBuf,
    pub cache: PathBuf,
}

impl AlignmentFiles {
    pub fn new(out: &Path) -> AlignmentFiles {
        AlignmentFiles {
            json: out.join("alignment.json"),
            markdown: out.join("alignment.md"),
            figure: out.join("alignment.png"),
            cache: out.join(SENSITIVITY_CACHE),
        }
    }
}

/// The mirror the reductions mapped, from their summaries (joined when they differ).
pub fn mirror_of(reduced: &[PathBuf]) -> String {
    let mut names: Vec<String> =
        reduced.iter().filter_map(|d| Summary::read(&ReductionPaths::new(d).summary()).ok()?.mirror).collect();
    names.dedup();
    if names.is_empty() {
        "the mirror".into()
    } else {
        names.join(" + ")
    }
}

/// Solves and writes everything; returns the solution and where it went.
pub fn align(reduced: &[PathBuf], model: &Path, out: &Path) -> Result<(Solution, AlignmentFiles)> {
    if reduced.is_empty() {
        return Err(Error::Rejected("no reduction to solve from".into()));
    }
    // Everything is read and checked before anything is written.
    let model = Model::read(model)?;
    let reductions = read_reductions(reduced)?;
    std::fs::create_dir_all(out).map_err(|e| Error::writing(out, e))?;
    let files = AlignmentFiles::new(out);
    let solution = solve_reductions(&model, &reductions, Some(&files.cache))?;
    write_solution(&solution, &files, &mirror_of(reduced))?;
    Ok((solution, files))
}

/// The solution's figure, Markdown and JSON — the JSON last: its presence says the set is
/// whole.
pub fn write_solution(solution: &Solution, files: &AlignmentFiles, mirror: &str) -> Result<()> {
    plot_solution(&files.figure, solution, mirror)?;
    write_markdown(&files.markdown, solution, mirror)?;
    solution.write(&files.json)
}

/// The solution for a reduction's own fits (in memory) against `model`, written into
/// `DIR/alignment/` — the alignment section of `reduce --model`.
pub fn align_reduction(
    dir: &Path,
    results: &[crate::beam::results::FeedResult],
    model: &Model,
    mirror: &str,
) -> Result<(Solution, AlignmentFiles)> {
    let out = dir.join("alignment");
    std::fs::create_dir_all(&out).map_err(|e| Error::writing(&out, e))?;
    let files = AlignmentFiles::new(&out);
    let solution = solve_reductions(model, &[(dir.to_path_buf(), results.to_vec())], Some(&files.cache))?;
    write_solution(&solution, &files, mirror)?;
    Ok((solution, files))
}
