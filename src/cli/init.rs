//! `moldy init NAME`: writes a new experiment file from the commented template, never over an existing file.

use std::io::Write as _;
use std::path::PathBuf;

use super::args::InitArgs;
use crate::error::UsageError;
use crate::spec::{template, SpecSource};

/// Writes `NAME.yaml` (or `--out`) and says what to do next. The text is loaded and checked before anything is
/// written, so that a bad name is refused like a bad spec and the file written always validates.
pub fn init(args: &InitArgs) -> Result<String, crate::Error> {
    let path = args.out.clone().unwrap_or_else(|| PathBuf::from(format!("{}.yaml", args.name)));
    let text = template(&args.name);
    SpecSource::from_text(&path, text.clone()).load()?;
    let mut file = match std::fs::OpenOptions::new().write(true).create_new(true).open(&path) {
        Ok(file) => file,
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => return Err(UsageError::Exists { path }.into()),
        Err(source) => return Err(UsageError::Write { path, source }.into()),
    };
    if let Err(source) = file.write_all(text.as_bytes()).and_then(|()| file.sync_all()) {
        // Not a half-written file in the user's way.
        let _ = std::fs::remove_file(&path);
        return Err(UsageError::Write { path, source }.into());
    }
    Ok(format!(
        "wrote {0}: every key with its default; edit it, then `moldy validate {0}` and `moldy run {0}`\n",
        path.display()
    ))
}
