//! What the command line points at: input files (or stdin) and output files.

use std::io::Read as _;
use std::path::Path;

use anyhow::Context as _;

/// The text of the file `source` names, or of stdin when it is `-`; errors name `flag`.
pub fn read_input(flag: &str, source: &str) -> anyhow::Result<String> {
    if source == "-" {
        let mut s = String::new();
        std::io::stdin()
            .read_to_string(&mut s)
            .with_context(|| format!("{flag} -: cannot read stdin"))?;
        Ok(s)
    } else {
        std::fs::read_to_string(source).with_context(|| format!("{flag} {source}: cannot read"))
    }
}

/// JSON text given inline, or the contents of the file it names ("" when absent).
pub fn json_arg(flag: &str, v: Option<&str>) -> anyhow::Result<String> {
    match v {
        None => Ok(String::new()),
        Some(t) if t.trim_start().starts_with('{') => Ok(t.to_owned()),
        Some(path) => {
            std::fs::read_to_string(path).with_context(|| format!("{flag} {path}: cannot read"))
        }
    }
}

/// Writes `text` to the file `flag` names.
pub fn write_output(flag: &str, path: &Path, text: &str) -> anyhow::Result<()> {
    write_bytes(flag, path, text.as_bytes())
}

/// Writes `bytes` to the file `flag` names.
pub fn write_bytes(flag: &str, path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    std::fs::write(path, bytes).with_context(|| format!("{flag} {}: cannot write", path.display()))
}
