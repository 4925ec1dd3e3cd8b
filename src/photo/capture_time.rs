//! When a photograph was taken: EXIF `DateTimeOriginal` with its sub-seconds and, when the
//! camera wrote it, its time-zone offset (`OffsetTimeOriginal`), as UNIX seconds (UTC).
//! The one place EXIF is read (kamadak-exif); JPEG and PNG both carry it.

use std::path::Path;

use crate::error::{Error, Location, Result};

/// The capture time of a photograph (UNIX s, UTC). `utc_offset_hours` is the camera's
/// zone, used when the photograph does not say; a photograph with neither is an error
/// naming it, as is one without a capture time.
pub fn capture_time(path: &Path, utc_offset_hours: Option<f64>) -> Result<f64> {
    let bad = |message: String| Error::input(Location::file(path), message);
    let file = std::fs::File::open(path).map_err(|e| Error::reading(path, e))?;
    let exif = exif::Reader::new()
        .read_from_container(&mut std::io::BufReader::new(file))
        .map_err(|e| bad(format!("no readable EXIF ({e}): the capture time is needed to match it to a dwell")))?;
    let ascii = |tag: exif::Tag| -> Option<Vec<u8>> {
        match &exif.get_field(tag, exif::In::PRIMARY)?.value {
            exif::Value::Ascii(parts) => parts.first().cloned(),
            _ => None,
        }
    };
    let original = ascii(exif::Tag::DateTimeOriginal).ok_or_else(|| bad("EXIF has no DateTimeOriginal".into()))?;
    let mut time = exif::DateTime::from_ascii(&original)
        .map_err(|e| bad(format!("EXIF DateTimeOriginal {:?}: {e}", String::from_utf8_lossy(&original))))?;
    if let Some(sub) = ascii(exif::Tag::SubSecTimeOriginal) {
        // Some cameras pad with spaces; a malformed sub-second field is not worth refusing.
        let _ = time.parse_subsec(&sub);
    }
    if let Some(offset) = ascii(exif::Tag::OffsetTimeOriginal) {
        time.parse_offset(&offset).map_err(|e| bad(format!("EXIF OffsetTimeOriginal: {e}")))?;
    }
    let offset_s = match (time.offset, utc_offset_hours) {
        (Some(minutes), _) => f64::from(minutes) * 60.0,
        (None, Some(hours)) => hours * 3600.0,
        (None, None) => {
            return Err(bad(
                "EXIF gives the local capture time without its time zone: give the camera's --camera-utc-offset".into(),
            ))
        }
    };
    let text = format!(
        "{:04}-{:02}-{:02}T{:02}:{:02}:{:02}Z",
        time.year, time.month, time.day, time.hour, time.minute, time.second
    );
    let local = humantime::parse_rfc3339(&text).map_err(|e| bad(format!("EXIF DateTimeOriginal {text}: {e}")))?;
    let seconds =
        local.duration_since(std::time::UNIX_EPOCH).map_err(|_| bad(format!("capture time {text} before 1970")))?;
    Ok(seconds.as_secs_f64() + f64::from(time.nanosecond.unwrap_or(0)) * 1e-9 - offset_s)
}
