//! URDF loading and validation (feature `urdf`). PLACEHOLDER: the URDF helper implements it.

use crate::error::Error;
use crate::model::Model;

/// Loads a model from URDF text, choosing the chain from the root to the link `tcp`.
pub fn model_from_urdf_str(_urdf: &str, _tcp: &str) -> Result<Model, Error> {
    Err(Error::urdf("document", "not implemented"))
}

/// Loads a model from a URDF file.
pub fn model_from_urdf_file(path: impl AsRef<std::path::Path>, tcp: &str) -> Result<Model, Error> {
    let text = std::fs::read_to_string(path.as_ref())
        .map_err(|e| Error::urdf("document", format!("cannot read {}: {e}", path.as_ref().display())))?;
    model_from_urdf_str(&text, tcp)
}
