//! CSV (and TOML) reading and writing for the file contracts in docs/formats.md.
//!
//! Readers locate columns by header name (extra columns are ignored, as the contracts
//! require) and report problems with the file, line and column. Writers go through a
//! temporary file that is renamed into place, so a failed write never leaves a
//! half-written output behind.

use std::fs;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::str::FromStr;

use crate::error::{Error, Location, Result};

/// A whole CSV file held as strings, with the line number of every record.
#[derive(Debug, Clone)]
pub struct CsvTable {
    source: PathBuf,
    headers: Vec<String>,
    rows: Vec<(u64, csv::StringRecord)>,
}

/// One data row of a [`CsvTable`], for typed field access with located errors.
#[derive(Clone, Copy)]
pub struct CsvRow<'a> {
    table: &'a CsvTable,
    index: usize,
}

impl CsvTable {
    /// Reads a file; `path` is also used to name the file in errors.
    pub fn read(path: &Path) -> Result<Self> {
        let bytes = fs::read(path).map_err(|e| Error::reading(path, e))?;
        Self::parse(path, &bytes)
    }

    /// Parses CSV bytes; `source` names the origin in error messages.
    pub fn parse(source: &Path, bytes: &[u8]) -> Result<Self> {
        let location = Location::file(source);
        if bytes.iter().all(|b| b.is_ascii_whitespace()) {
            return Err(Error::input(location, "empty file: expected a header row and data rows"));
        }
        let mut reader = csv::ReaderBuilder::new().trim(csv::Trim::All).comment(Some(b'#')).from_reader(bytes);
        let headers: Vec<String> =
            reader.headers().map_err(|e| csv_error(source, e))?.iter().map(str::to_string).collect();
        let mut rows = Vec::new();
        for record in reader.records() {
            let record = record.map_err(|e| csv_error(source, e))?;
            let line = record.position().map_or(0, |p| p.line());
            // Blank lines show up as single empty fields; they carry no data.
            if record.len() == 1 && record[0].is_empty() {
                continue;
            }
            rows.push((line, record));
        }
        Ok(CsvTable { source: source.to_path_buf(), headers, rows })
    }

    pub fn source(&self) -> &Path {
        &self.source
    }

    pub fn headers(&self) -> &[String] {
        &self.headers
    }

    pub fn len(&self) -> usize {
        self.rows.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    pub fn rows(&self) -> impl Iterator<Item = CsvRow<'_>> {
        (0..self.rows.len()).map(move |index| CsvRow { table: self, index })
    }

    /// Index of a required column, or an error naming it and the columns found.
    pub fn column(&self, name: &str) -> Result<usize> {
        self.optional_column(name).ok_or_else(|| {
            Error::input(
                Location::file(&self.source).at_line(1).at_column(name),
                format!("missing column '{name}' (header has: {})", self.headers.join(",")),
            )
        })
    }

    pub fn optional_column(&self, name: &str) -> Option<usize> {
        self.headers.iter().position(|h| h == name)
    }

    /// Fails unless the file has at least one data row.
    pub fn require_rows(&self, what: &str) -> Result<()> {
        if self.rows.is_empty() {
            return Err(Error::input(
                Location::file(&self.source).at_line(2),
                format!("no data rows: expected {what}"),
            ));
        }
        Ok(())
    }
}

impl CsvRow<'_> {
    pub fn line(&self) -> u64 {
        self.table.rows[self.index].0
    }

    pub fn index(&self) -> usize {
        self.index
    }

    pub fn raw(&self, column: usize) -> &str {
        self.table.rows[self.index].1.get(column).unwrap_or("")
    }

    /// Location of a field, for errors raised by callers that validate values.
    pub fn location(&self, column: usize) -> Location {
        let name = &self.table.headers[column];
        Location::file(&self.table.source).at_line(self.line()).at_column(format!("'{name}' ({})", column + 1))
    }

    /// Parses a field, naming file, line and column if it is not a `T`.
    pub fn parse<T: FromStr>(&self, column: usize, expected: &str) -> Result<T> {
        let text = self.raw(column);
        text.parse::<T>()
            .map_err(|_| Error::input(self.location(column), format!("expected {expected}, found {text:?}")))
    }

    /// A finite floating-point field.
    pub fn f64(&self, column: usize) -> Result<f64> {
        let value: f64 = self.parse(column, "a number")?;
        if value.is_finite() {
            Ok(value)
        } else {
            Err(Error::input(self.location(column), format!("expected a finite number, found {value}")))
        }
    }
}

fn csv_error(source: &Path, error: csv::Error) -> Error {
    let mut location = Location::file(source);
    if let Some(position) = error.position() {
        location = location.at_line(position.line());
    }
    let message = match error.kind() {
        csv::ErrorKind::UnequalLengths { expected_len, len, .. } => {
            format!("expected {expected_len} fields like the header, found {len}")
        }
        csv::ErrorKind::Utf8 { .. } => "not valid UTF-8 text".to_string(),
        _ => error.to_string(),
    };
    Error::input(location, message)
}

/// Writes a file through a temporary sibling that is renamed into place on success.
pub fn write_atomically(path: &Path, write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>) -> Result<()> {
    let path = &output_target(path)?;
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        fs::create_dir_all(parent).map_err(|e| Error::writing(parent, e))?;
    }
    let temporary = partial_path(path);
    let result = (|| {
        let mut out = BufWriter::new(fs::File::create(&temporary)?);
        write(&mut out)?;
        out.flush()?;
        out.get_ref().sync_all()?;
        Ok(())
    })();
    let result = result.and_then(|()| fs::rename(&temporary, path));
    result.map_err(|e| {
        let _ = fs::remove_file(&temporary);
        Error::writing(path, e)
    })
}

/// Writes several outputs, each atomically as [`write_atomically`] does, but made durable
/// together: every file is first written under its temporary name, then all are synced at
/// once, then all renamed into place. A report's hundred small figures and FITS files each
/// waited for their own flush to the disk before; concurrent flushes share the
/// filesystem's journal commits. A failure while staging (an unwritable target, a full
/// disk) replaces none of the outputs and leaves no temporary file.
pub fn write_files_atomically(files: &[(PathBuf, Vec<u8>)]) -> Result<()> {
    // (temporary, target) of every file written so far, removed again on any failure.
    let mut staged: Vec<(PathBuf, PathBuf)> = Vec::with_capacity(files.len());
    let discard = |staged: &[(PathBuf, PathBuf)]| {
        for (temporary, _) in staged {
            let _ = fs::remove_file(temporary);
        }
    };
    for (path, bytes) in files {
        let target = match output_target(path) {
            Ok(target) => target,
            Err(e) => {
                discard(&staged);
                return Err(e);
            }
        };
        let temporary = partial_path(&target);
        let written = (|| {
            if let Some(parent) = target.parent().filter(|p| !p.as_os_str().is_empty()) {
                fs::create_dir_all(parent)?;
            }
            // Closed once written: the files are synced through fresh handles, so a large
            // batch never holds a descriptor per file.
            fs::File::create(&temporary)?.write_all(bytes)
        })();
        if let Err(e) = written {
            let _ = fs::remove_file(&temporary);
            discard(&staged);
            return Err(Error::writing(&target, e));
        }
        staged.push((temporary, target));
    }
    // The flushes wait on the disk, not the processor: a few threads more than cores.
    let threads = staged.len().clamp(1, 8);
    let failure = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads)
            .map(|first| {
                let staged = &staged;
                scope.spawn(move || {
                    staged.iter().skip(first).step_by(threads).find_map(|(temporary, target)| {
                        fs::File::open(temporary).and_then(|f| f.sync_all()).err().map(|e| Error::writing(target, e))
                    })
                })
            })
            .collect();
        workers.into_iter().find_map(|w| w.join().unwrap_or_else(|panic| std::panic::resume_unwind(panic)))
    });
    if let Some(error) = failure {
        discard(&staged);
        return Err(error);
    }
    for (k, (temporary, target)) in staged.iter().enumerate() {
        if let Err(e) = fs::rename(temporary, target) {
            discard(&staged[k..]);
            return Err(Error::writing(target, e));
        }
    }
    Ok(())
}

/// Where an output really goes: through a symbolic link to its target (so the link
/// survives), refusing anything that is not a regular file — renaming over a device node
/// or a folder would replace it.
pub fn output_target(path: &Path) -> Result<std::path::PathBuf> {
    let target = match fs::symlink_metadata(path) {
        Ok(meta) if meta.file_type().is_symlink() => fs::canonicalize(path).unwrap_or_else(|_| {
            // A dangling link: write where it points.
            fs::read_link(path).map_or_else(|_| path.to_path_buf(), |t| path.parent().unwrap_or(Path::new("")).join(t))
        }),
        _ => path.to_path_buf(),
    };
    match fs::metadata(&target) {
        Ok(meta) if !meta.is_file() => Err(Error::writing(
            &target,
            std::io::Error::other("not a regular file: refusing to replace it with an output"),
        )),
        _ => Ok(target),
    }
}

/// A temporary name beside `path`, unique to this process and call, so two writers of one
/// output never share (and corrupt) a temporary file.
pub fn partial_path(path: &Path) -> std::path::PathBuf {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let file_name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{file_name}.{}.{n}.partial", std::process::id()))
}

/// The process that staged `name`, when `name` is a temporary [`partial_path`] made
/// (`.<output>.<pid>.<n>.partial`); `None` for any other file, so a cleanup of stale
/// temporaries never touches a file hotspot did not write.
pub fn partial_owner(name: &str) -> Option<u32> {
    let inner = name.strip_prefix('.')?.strip_suffix(".partial")?;
    let mut parts = inner.rsplitn(3, '.');
    let (n, pid, output) = (parts.next()?, parts.next()?, parts.next()?);
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    (digits(n) && digits(pid) && !output.is_empty()).then(|| pid.parse().ok()).flatten()
}

/// Removes the temporaries [`partial_path`] left in `dir` (not below it) by processes
/// that were killed while writing, keeping this process's own. The caller must hold
/// whatever guarantees no other live process is writing `dir` (a reduction's lock).
pub fn remove_stale_partials(dir: &Path) -> Result<()> {
    let Ok(entries) = fs::read_dir(dir) else { return Ok(()) };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let is_file = entry.file_type().is_ok_and(|t| t.is_file());
        if is_file && partial_owner(&name).is_some_and(|pid| pid != std::process::id()) {
            let path = entry.path();
            fs::remove_file(&path).map_err(|e| Error::writing(&path, e))?;
        }
    }
    Ok(())
}

/// Writes a CSV table (header + rows of already-formatted fields) atomically.
pub fn write_csv(path: &Path, header: &[&str], rows: impl IntoIterator<Item = Vec<String>>) -> Result<()> {
    write_atomically(path, |out| {
        let mut writer = csv::Writer::from_writer(out);
        writer.write_record(header)?;
        for row in rows {
            writer.write_record(&row)?;
        }
        writer.flush()?;
        Ok(())
    })
}

/// Formats a float so that it reads back to the identical value (shortest round trip).
pub fn fmt_f64(value: f64) -> String {
    format!("{value}")
}

/// Parses a TOML document into `T`; errors name the file and the line.
pub fn parse_toml<T: serde::de::DeserializeOwned>(source: &Path, text: &str) -> Result<T> {
    toml::from_str(text).map_err(|e| {
        let mut location = Location::file(source);
        let mut message = e.message().trim_end().to_string();
        if let Some(span) = e.span().filter(|s| s.start <= text.len()) {
            let line = text[..span.start].matches('\n').count();
            location = location.at_line(line as u64 + 1);
            // The parser's words ("invalid date" for `pols = 0-1`) make sense only next to
            // the line they are about.
            if let Some(content) = text.lines().nth(line).map(str::trim).filter(|l| !l.is_empty()) {
                let shown: String = content.chars().take(120).collect();
                message = format!("{message} in `{shown}`");
            }
        }
        Error::input(location, message)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn leftovers(dir: &Path) -> Vec<String> {
        let mut found = Vec::new();
        for entry in fs::read_dir(dir).unwrap() {
            let entry = entry.unwrap();
            if entry.file_type().unwrap().is_dir() {
                found.extend(leftovers(&entry.path()));
            } else if entry.file_name().to_string_lossy().ends_with(".partial") {
                found.push(entry.path().display().to_string());
            }
        }
        found
    }

    #[test]
    fn only_the_temporaries_partial_path_makes_are_recognised() {
        let staged = partial_path(Path::new("out/maps.parquet"));
        let name = staged.file_name().unwrap().to_str().unwrap();
        assert_eq!(partial_owner(name), Some(std::process::id()));
        assert_eq!(partial_owner(".feed00_pol0.png.4242.17.partial"), Some(4242));
        for other in [
            "notes.partial",
            ".notes.partial",
            ".x.12.partial",
            "maps.parquet.12.3.partial",
            "..12.3.partial",
            ".a.b.c.partial",
            ".a.1x.2.partial",
        ] {
            assert_eq!(partial_owner(other), None, "{other}");
        }
    }

    #[test]
    fn a_batch_of_outputs_lands_whole_through_links_and_new_folders() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let (real, link) = (d.join("real.png"), d.join("link.png"));
        fs::write(&real, b"old").unwrap();
        std::os::unix::fs::symlink(&real, &link).unwrap();
        let files = vec![
            (d.join("maps/beam_f00_p0.fits"), vec![1u8; 5760]),
            (link.clone(), b"new picture".to_vec()),
            (d.join("empty.txt"), Vec::new()),
        ];
        write_files_atomically(&files).unwrap();
        assert_eq!(fs::read(d.join("maps/beam_f00_p0.fits")).unwrap(), vec![1u8; 5760]);
        assert_eq!(fs::read(&real).unwrap(), b"new picture", "written to the link's target");
        assert!(fs::symlink_metadata(&link).unwrap().file_type().is_symlink(), "the link survives");
        assert_eq!(fs::read(d.join("empty.txt")).unwrap(), b"");
        assert!(leftovers(d).is_empty(), "{:?}", leftovers(d));
    }

    #[test]
    fn a_batch_that_cannot_be_staged_replaces_nothing_and_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        fs::write(d.join("a.png"), b"earlier").unwrap();
        fs::create_dir(d.join("b.png")).unwrap();
        // The folder in an output's place is refused; so is a file whose folder is a file.
        for blocked in [d.join("b.png"), d.join("a.png/c.png")] {
            let files = vec![
                (d.join("a.png"), b"later".to_vec()),
                (blocked.clone(), b"x".to_vec()),
                (d.join("d.png"), b"y".to_vec()),
            ];
            let error = write_files_atomically(&files).unwrap_err().to_string();
            assert!(error.contains(&blocked.display().to_string()), "{error}");
            assert_eq!(fs::read(d.join("a.png")).unwrap(), b"earlier", "nothing replaced");
            assert!(!d.join("d.png").exists(), "nothing new written");
            assert!(d.join("b.png").is_dir());
            assert!(leftovers(d).is_empty(), "{:?}", leftovers(d));
        }
    }
}
