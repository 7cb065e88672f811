//! A folder of frames with rotations relative to the first (`--relative`): the CSV
//! `file,rotation[,pitch,roll][,time]`, checked line by line before any frame is processed.
//! A rotation is in degrees clockwise seen from above, the sense of a heading.

use super::{
    check_size, load_options, parse_csv_time, parse_num, read_csv, split_csv, Dataset, Skipped,
    Source,
};
use crate::cli::usage;
use skycompass::calibration::fit::{FrameReference, RelativeSun};
use skycompass::config::Config;
use skycompass::formats::frame_file::load_frame_with;
use skycompass::geometry::coordinates::Tilt;
use skycompass::geometry::sun::{sun_position, Atmosphere, Position, SunAngles};
use std::collections::BTreeMap;
use std::path::Path;

/// The base sun of a frame without a time: azimuth 0 (the fit adds the bearing) and an
/// elevation the fit replaces.
const UNTIMED_SUN: SunAngles = SunAngles {
    azimuth_deg: 0.0,
    elevation_deg: 45.0,
};

/// Opens a frame folder with a relative CSV. With a time on every line and a place, each
/// frame's sun comes from SPA and only the first frame's heading is unknown; otherwise the
/// sun's bearing and elevation in the first frame are.
pub(super) fn open(
    dir: &Path,
    csv_path: &Path,
    config: Config,
    position: Option<Position>,
) -> anyhow::Result<Dataset> {
    let (header, lines) = read_csv(csv_path)?;
    let cols = split_csv(&header);
    let find = |name: &str| cols.iter().position(|c| c == name);
    let (Some(fc), Some(rc)) = (find("file"), find("rotation")) else {
        return Err(usage(format!(
            "{}, line 1: --relative needs the columns file,rotation[,pitch,roll][,time] (got {header:?})",
            csv_path.display()
        )));
    };
    let (pc, oc, tc) = (find("pitch"), find("roll"), find("time"));
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    let mut rows = Vec::new();
    for (n, l) in &lines {
        let line = n + 1;
        let v = split_csv(l);
        if v.len() < cols.len() {
            return Err(usage(format!(
                "{}, line {line}: {} values for the {} columns of the header",
                csv_path.display(),
                v.len(),
                cols.len()
            )));
        }
        let get = |i: usize| v.get(i).map(String::as_str).unwrap_or("");
        let name = get(fc).to_string();
        if name.is_empty() {
            return Err(usage(format!(
                "{}, line {line}: no frame file named",
                csv_path.display()
            )));
        }
        if let Some(first) = seen.insert(name.clone(), line) {
            return Err(usage(format!(
                "{}, line {line}: frame {name:?} is listed twice (first on line {first})",
                csv_path.display()
            )));
        }
        let path = dir.join(&name);
        if !path.is_file() {
            return Err(usage(format!(
                "{}, line {line}: frame {} does not exist or is not a file",
                csv_path.display(),
                path.display()
            )));
        }
        let rotation = parse_num(get(rc), "rotation", csv_path, line)?;
        let tilt = Tilt {
            pitch_deg: pc.map_or(Ok(0.0), |i| parse_num(get(i), "pitch", csv_path, line))?,
            roll_deg: oc.map_or(Ok(0.0), |i| parse_num(get(i), "roll", csv_path, line))?,
        };
        let time = match tc.map(get).filter(|t| !t.is_empty()) {
            Some(t) => Some(parse_csv_time(t, csv_path, line)?),
            None => None,
        };
        rows.push((line, path, rotation, tilt, time));
    }
    if rows.is_empty() {
        return Err(usage(format!("{}: lists no frames", csv_path.display())));
    }
    let timed_rows = rows.iter().filter(|r| r.4.is_some()).count();
    if timed_rows != 0 && timed_rows != rows.len() {
        let line = rows.iter().find(|r| r.4.is_none()).map_or(0, |r| r.0);
        return Err(usage(format!(
            "{}, line {line}: no time, while {timed_rows} other lines have one (give a time on \
             every line or on none)",
            csv_path.display()
        )));
    }
    let timed = timed_rows > 0 && position.is_some();
    if timed_rows > 0 && position.is_none() {
        eprintln!(
            "skycompass: note: {} has times but no place is given (--lat/--lon or [location]); \
             the sun's bearing and elevation are fitted as without times",
            csv_path.display()
        );
    }
    let bits = config.sensor.pixel_format.map(|f| f.format.bits());
    let mut references = Vec::with_capacity(rows.len());
    let mut times = Vec::new();
    let mut files = Vec::with_capacity(rows.len());
    let mut size = None;
    for (line, path, rotation, tilt, time) in rows {
        let img = load_frame_with(&path, &load_options(&config, bits))
            .map_err(|e| usage(format!("{}, line {line}: {e}", csv_path.display())))?;
        size.get_or_insert((img.width, img.height));
        let sun = match (timed, time, position) {
            (true, Some(t), Some(p)) => {
                times.push(t);
                sun_position(&t, &p, Some(Atmosphere::default())).map_err(|e| {
                    usage(format!(
                        "{}, line {line}: sun position at {t}: {e}",
                        csv_path.display()
                    ))
                })?
            }
            _ => UNTIMED_SUN,
        };
        if sun.elevation_deg <= 0.0 {
            return Err(usage(format!(
                "{}, line {line}: the sun is {:.2}° below the horizon at that time and place",
                csv_path.display(),
                -sun.elevation_deg
            )));
        }
        references.push(FrameReference {
            sun,
            heading_deg: rotation,
            tilt,
        });
        files.push(path);
    }
    check_size(size, &config)?;
    Ok(Dataset {
        source: Source::Folder(files),
        config,
        references,
        times,
        used: Vec::new(),
        skipped: Skipped::default(),
        unreadable_files: Skipped::default(),
        time_sources: BTreeMap::new(),
        max_attitude_gap_s: None,
        unreadable: Default::default(),
        bits,
        relative: Some(RelativeSun {
            fit_elevation: !timed,
        }),
        csv: Some(csv_path.to_path_buf()),
    })
}
