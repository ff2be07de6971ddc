//! The controller variants: the list of them and their names, read by every layer (the binding's
//! `nsb.VARIANTS`, the CLI, the plots, the experiment, the logs' metadata) from here.
//!
//! [`Variant`] is declared in [`crate::books`], whose rules it selects.

pub use crate::books::Variant;

impl Variant {
    /// Every variant, the baseline first (the order the experiment runs them in).
    pub const ALL: [Variant; 2] = [Variant::ConstantGain, Variant::Bypass];

    /// The variant's name: what Python's `variant=`, the CLI, TOML files and the logs' metadata
    /// call it (serde uses the same name).
    pub const fn name(self) -> &'static str {
        match self {
            Variant::Bypass => "bypass",
            Variant::ConstantGain => "constant",
        }
    }

    /// A label for legends and tables.
    pub const fn label(self) -> &'static str {
        match self {
            Variant::Bypass => "null-space bypass",
            Variant::ConstantGain => "constant gain (no bypass)",
        }
    }

    /// The variant named `name` ([`Variant::name`]; `"constant_gain"`, the name of earlier
    /// versions, is accepted too).
    pub fn from_name(name: &str) -> Option<Variant> {
        match name {
            "constant_gain" => Some(Variant::ConstantGain),
            _ => Variant::ALL.into_iter().find(|v| v.name() == name),
        }
    }
}

impl std::fmt::Display for Variant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}
