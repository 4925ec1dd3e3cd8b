//! SHA-256 of the files a run or reduction records, computed where the page cache holds
//! them, and in the background while the files are read.

use std::fs;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// SHA-256 of a file, hex.
pub fn sha256_file(path: &Path) -> Result<String> {
    use sha2::{Digest, Sha256};
    use std::io::Read;
    let hex = |digest: &[u8]| digest.iter().map(|b| format!("{b:02x}")).collect();
    let mut file = fs::File::open(path).map_err(|e| Error::reading(path, e))?;
    // Hashed where the page cache holds it: read() would first copy every byte into a buffer
    // (on a 4 GB archive that copy was a sixth of the hashing's CPU time).
    if file.metadata().is_ok_and(|m| m.is_file() && m.len() > 0) {
        // SAFETY: opened read-only; a file changed while it is hashed gives a hash of neither
        // version, as any reader would (one cut short under the mapping ends the process).
        if let Ok(map) = unsafe { memmap2::Mmap::map(&file) } {
            return Ok(hex(&Sha256::digest(&map[..])));
        }
    }
    // Where a mapping is refused (a pipe, a special file): streamed through one reused
    // buffer, not read whole (its size in fresh, zeroed pages for a hash that needs 64 bytes
    // at a time).
    let mut hasher = Sha256::new();
    let mut buffer = vec![0u8; 1 << 20];
    loop {
        match file.read(&mut buffer) {
            Ok(0) => break,
            Ok(n) => hasher.update(&buffer[..n]),
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(Error::reading(path, e)),
        }
    }
    Ok(hex(&hasher.finalize()))
}

/// SHA-256 of files computed one after another on a thread of its own, so that hashing an
/// input (~1 GB/s) overlaps with reading and reducing it instead of preceding it.
pub struct BackgroundHashes {
    paths: Vec<PathBuf>,
    running: std::sync::Mutex<Option<std::thread::JoinHandle<Result<Vec<String>>>>>,
    done: std::sync::OnceLock<Vec<String>>,
}

impl BackgroundHashes {
    pub fn start(paths: Vec<PathBuf>) -> BackgroundHashes {
        let list = paths.clone();
        let handle = std::thread::spawn(move || list.iter().map(|p| sha256_file(p)).collect());
        BackgroundHashes { paths, running: std::sync::Mutex::new(Some(handle)), done: std::sync::OnceLock::new() }
    }

    /// Each file with its SHA-256 (hex), in the order given; waits for the thread.
    pub fn wait(&self) -> Result<Vec<(PathBuf, String)>> {
        // The lock is held through the join: a second caller waits for the first's result.
        let mut running = self.running.lock().map_err(|_| Error::Runtime("hashing thread poisoned".into()))?;
        if self.done.get().is_none() {
            let hashes = match running.take() {
                Some(handle) => handle.join().map_err(|_| Error::Runtime("the hashing thread panicked".into()))??,
                None => return Err(Error::Runtime("hashing the inputs failed (reported earlier)".into())),
            };
            let _ = self.done.set(hashes);
        }
        drop(running);
        let hashes = self.done.get().expect("set above");
        Ok(self.paths.iter().cloned().zip(hashes.iter().cloned()).collect())
    }
}
#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn file_hashes_match_the_nist_vectors_and_the_whole_buffer_digest_mapped_or_streamed() {
        use sha2::{Digest, Sha256};
        let dir = std::env::temp_dir().join(format!("hotspot-sha-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        let abc = dir.join("abc");
        fs::write(&abc, b"abc").unwrap();
        assert_eq!(sha256_file(&abc).unwrap(), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
        let million = dir.join("million");
        fs::write(&million, vec![b'a'; 1_000_000]).unwrap();
        assert_eq!(sha256_file(&million).unwrap(), "cdc76e5c9914fb9281a1c7e284d73e67f1809a48a497200e046d39ccc7112cd0");
        // Longer than the read buffer, and not a multiple of it or of the 64-byte block.
        let bytes: Vec<u8> = (0..3_000_017u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 24) as u8).collect();
        let long = dir.join("long");
        fs::write(&long, &bytes).unwrap();
        let whole: String = Sha256::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(sha256_file(&long).unwrap(), whole);
        // An empty file and a special file are not mapped: they stream (the empty digest).
        let empty = dir.join("empty");
        fs::write(&empty, b"").unwrap();
        let nothing = "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855";
        assert_eq!(sha256_file(&empty).unwrap(), nothing);
        if Path::new("/dev/null").exists() {
            assert_eq!(sha256_file(Path::new("/dev/null")).unwrap(), nothing);
        }
        assert!(matches!(sha256_file(&dir.join("absent")), Err(Error::Io { input: true, .. })));
        fs::remove_dir_all(&dir).unwrap();
    }
}
