//! Whole-file writes that a crash cannot leave half done: the bytes go to a
//! temporary file in the target's folder, are flushed to disk (`fsync`),
//! and the temporary file is renamed over the target, whose folder is then
//! flushed too so the new name itself survives a power loss. A kill at any
//! moment leaves either the old file or the new one, never a partial one
//! (at worst a stray `.tmp*` file beside it, which nothing reads).

use std::fs::File;
use std::io::{self, Write};
use std::path::Path;

/// Replace (or create) `path` with `bytes`, atomically and durably.
pub fn atomic_write(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let tmp = staged(path, bytes)?;
    tmp.persist(path).map_err(|e| e.error)?;
    sync_dir(path)
}

/// Like [`atomic_write`], but refuse (with [`io::ErrorKind::AlreadyExists`])
/// when `path` exists, without a window in which another writer's file
/// could be replaced.
pub fn atomic_write_new(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let tmp = staged(path, bytes)?;
    tmp.persist_noclobber(path).map_err(|e| e.error)?;
    sync_dir(path)
}

/// The bytes in a synced temporary file beside `path` (removed if dropped),
/// with the permissions `path` has, or a new file's (`0o666` less the
/// umask, as `std::fs::write` gives; a temporary file's own are `0o600`).
fn staged(path: &Path, bytes: &[u8]) -> io::Result<tempfile::NamedTempFile> {
    let mut b = tempfile::Builder::new();
    let prefix = format!(
        ".{}.",
        path.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    );
    b.prefix(&prefix).suffix(".tmp");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        b.permissions(std::fs::Permissions::from_mode(0o666));
    }
    let mut tmp = b.tempfile_in(folder(path))?;
    if let Ok(old) = std::fs::metadata(path) {
        tmp.as_file().set_permissions(old.permissions())?;
    }
    tmp.write_all(bytes)?;
    tmp.as_file().sync_all()?;
    Ok(tmp)
}

/// The folder `path` lives in (`.` for a bare file name).
fn folder(path: &Path) -> &Path {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    }
}

/// Flush `path`'s folder, so a rename or a new file in it is on disk.
/// Folders cannot be opened as files on Windows; there the rename is
/// already durable once it returns.
pub fn sync_dir(path: &Path) -> io::Result<()> {
    if cfg!(unix) {
        File::open(folder(path))?.sync_all()?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_creates_and_refuses_without_leftovers() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.s3f");
        atomic_write(&p, b"one").unwrap();
        atomic_write(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        let e = atomic_write_new(&p, b"three").unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::AlreadyExists);
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        let q = dir.path().join("new.s3fd");
        atomic_write_new(&q, b"fresh").unwrap();
        assert_eq!(std::fs::read(&q).unwrap(), b"fresh");
        let names: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names.len(), 2, "no temporary file left: {names:?}");
        // The permissions of a plain write, and of the file replaced.
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let plain = dir.path().join("plain");
            std::fs::write(&plain, b"x").unwrap();
            let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
            assert_eq!(mode(&q), mode(&plain));
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o640)).unwrap();
            atomic_write(&p, b"four").unwrap();
            assert_eq!(mode(&p), 0o640);
        }
        // A folder that does not exist is an error, not a panic.
        assert!(atomic_write(&dir.path().join("no/such/m.s3f"), b"x").is_err());
    }
}
