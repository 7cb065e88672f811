//! Writing rendered figures: `NAME.png` and `NAME.svg` in an output directory, each through a
//! temporary file and a rename.

use super::dataset::write_atomically;
use anyhow::Context;
use skycompass::figures::Rendered;
use std::path::{Path, PathBuf};

/// Writes figures into one directory.
pub struct FigureWriter {
    dir: PathBuf,
}

impl FigureWriter {
    /// Figures go to `dir` (which must exist).
    pub fn new(dir: &Path) -> Self {
        Self {
            dir: dir.to_path_buf(),
        }
    }

    /// Writes `name.png` and `name.svg`.
    pub fn write(&self, name: &str, fig: &Rendered) -> anyhow::Result<()> {
        let png = self.dir.join(format!("{name}.png"));
        write_atomically(&png, |tmp| {
            fig.png
                .save_with_format(tmp, image::ImageFormat::Png)
                .with_context(|| format!("writing {}", tmp.display()))
        })?;
        let svg = self.dir.join(format!("{name}.svg"));
        write_atomically(&svg, |tmp| {
            std::fs::write(tmp, &fig.svg).with_context(|| format!("writing {}", tmp.display()))
        })
    }
}
