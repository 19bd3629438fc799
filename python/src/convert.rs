//! Observations to NumPy and back.
//!
//! Out: `rgb` uint8 `(V, H, W, 3)`, `depth` float32 `(V, H, W, 1)` (metres), `lidar` float32
//! `(R,)` (metres, `inf` beyond range), `instruction` `{"text", "tokens"}`, `episode_id`, and
//! with `pose=True` `position` float64 `(3,)` and `heading` (radians). The views are separate
//! images in Rust, so each array is one copy of them into a buffer NumPy then owns (no second
//! copy); stacked observations of `VectorVlnEnv` are one copy too.

use crate::errors;
use clash_core::observation::{DepthImage, Panorama, RgbImage, View};
use clash_core::{Episode, LidarScan, Observation, Pose, SensorConfig, Vec3};
use clash_eval::runner::EpisodeRecord;
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray4, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// Observations flattened into the buffers NumPy will own, made without the GIL (the copy of
/// the views is the only copy).
pub struct Packed {
    n: usize,
    views: usize,
    rgb: Option<(Vec<u8>, [usize; 3])>,
    depth: Option<(Vec<f32>, [usize; 3])>,
    lidar: Option<(Vec<f32>, usize)>,
    positions: Vec<f64>,
    headings: Vec<f64>,
}

/// `[h, w]` of a part every view of every observation has, with the same size.
fn common_size(
    obs: &[&Observation],
    size: impl Fn(&View) -> Option<[usize; 2]>,
) -> Option<[usize; 2]> {
    let first = size(obs.first()?.panorama.views.first()?)?;
    obs.iter()
        .all(|o| o.panorama.views.iter().all(|v| size(v) == Some(first)))
        .then_some(first)
}

pub fn pack(obs: &[&Observation]) -> Packed {
    let views = obs.first().map_or(0, |o| o.panorama.views.len());
    let all_views = || obs.iter().flat_map(|o| o.panorama.views.iter());
    let rgb = common_size(obs, |v| v.rgb.as_ref().map(|i| [i.height, i.width])).map(|[h, w]| {
        let parts: Vec<&[u8]> = all_views()
            .map(|v| v.rgb.as_ref().map_or(&[][..], |i| &i.data[..]))
            .collect();
        (concat(&parts, h * w * 3), [h, w, 3])
    });
    let depth = common_size(obs, |v| v.depth.as_ref().map(|i| [i.height, i.width])).map(|[h, w]| {
        let parts: Vec<&[f32]> = all_views()
            .map(|v| v.depth.as_ref().map_or(&[][..], |i| &i.data_m[..]))
            .collect();
        (concat(&parts, h * w), [h, w, 1])
    });
    let rays = obs
        .first()
        .and_then(|o| o.lidar.as_ref())
        .map(|l| l.ranges_m.len());
    let lidar = rays
        .filter(|&r| {
            obs.iter()
                .all(|o| o.lidar.as_ref().map(|l| l.ranges_m.len()) == Some(r))
        })
        .map(|r| {
            let mut buf = Vec::with_capacity(r * obs.len());
            for o in obs {
                buf.extend_from_slice(o.lidar.as_ref().map_or(&[][..], |l| &l.ranges_m));
            }
            (buf, r)
        });
    Packed {
        n: obs.len(),
        views,
        rgb,
        depth,
        lidar,
        positions: obs
            .iter()
            .flat_map(|o| o.pose.position.to_array())
            .collect(),
        headings: obs.iter().map(|o| o.pose.heading_rad).collect(),
    }
}

/// `parts` (each `len` long) one after another, copied on rayon's threads: the buffer comes
/// zeroed from the allocator's fresh pages, and its page faults spread over the cores too.
fn concat<T: Copy + Default + Send + Sync>(parts: &[&[T]], len: usize) -> Vec<T> {
    use rayon::prelude::*;
    let mut buf = vec![T::default(); parts.len() * len];
    buf.par_chunks_mut(len.max(1))
        .zip(parts.par_iter())
        .for_each(|(dst, src)| {
            // Equal lengths (common_size checked every view); min() keeps a bug from panicking.
            let n = src.len().min(dst.len());
            dst[..n].copy_from_slice(&src[..n]);
        });
    buf
}

fn instruction<'py>(py: Python<'py>, e: &Episode) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("text", &e.instruction.instruction_text)?;
    let tokens: Vec<i64> = e
        .instruction
        .instruction_tokens
        .iter()
        .map(|&t| t as i64)
        .collect();
    d.set_item("tokens", PyArray1::from_vec(py, tokens))?;
    d.set_item("trajectory_id", e.trajectory_id)?;
    Ok(d)
}

/// One packed observation as a dict.
pub fn observation_dict<'py>(
    py: Python<'py>,
    p: Packed,
    episode: Option<&Episode>,
    pose: bool,
) -> PyResult<Bound<'py, PyDict>> {
    packed_dict(py, p, &[episode.cloned()], pose, false)
}

/// Observations of several environments, each array with a leading `(N,)` axis; the
/// instructions and episode ids as lists.
pub fn stacked_dict<'py>(
    py: Python<'py>,
    p: Packed,
    episodes: &[Option<Episode>],
    pose: bool,
) -> PyResult<Bound<'py, PyDict>> {
    packed_dict(py, p, episodes, pose, true)
}

fn packed_dict<'py>(
    py: Python<'py>,
    p: Packed,
    episodes: &[Option<Episode>],
    pose: bool,
    stacked: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let lead = |rest: &[usize]| -> Vec<usize> {
        let mut s = Vec::with_capacity(rest.len() + 1);
        if stacked {
            s.push(p.n);
        }
        s.extend_from_slice(rest);
        s
    };
    if let Some((buf, [h, w, c])) = p.rgb {
        d.set_item(
            "rgb",
            PyArray1::from_vec(py, buf).reshape(lead(&[p.views, h, w, c]))?,
        )?;
    }
    if let Some((buf, [h, w, c])) = p.depth {
        d.set_item(
            "depth",
            PyArray1::from_vec(py, buf).reshape(lead(&[p.views, h, w, c]))?,
        )?;
    }
    if let Some((buf, rays)) = p.lidar {
        d.set_item("lidar", PyArray1::from_vec(py, buf).reshape(lead(&[rays]))?)?;
    }
    if pose {
        d.set_item(
            "position",
            PyArray1::from_vec(py, p.positions).reshape(lead(&[3]))?,
        )?;
        if stacked {
            d.set_item("heading", PyArray1::from_vec(py, p.headings))?;
        } else {
            d.set_item("heading", p.headings.first().copied().unwrap_or_default())?;
        }
    }
    let mut instructions = Vec::new();
    let mut ids = Vec::new();
    for e in episodes.iter().flatten() {
        instructions.push(instruction(py, e)?);
        ids.push(e.episode_id);
    }
    if stacked {
        d.set_item("instruction", instructions)?;
        d.set_item("episode_id", ids)?;
    } else if let (Some(i), Some(id)) = (instructions.pop(), ids.pop()) {
        d.set_item("instruction", i)?;
        d.set_item("episode_id", id)?;
    }
    Ok(d)
}

/// A finished episode's record: every measure `clash eval` computes (`tl`, `ne`, `osr`, `sr`,
/// `spl`, `ndtw`, `sdtw`, `steps`, `collisions`, …; `None` where the episode lacks what one
/// needs), `d0`, `stopped`, `episode_id`, `scene_id`.
pub fn record_dict<'py>(py: Python<'py>, r: &EpisodeRecord) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (k, v) in &r.measures {
        d.set_item(k, *v)?;
    }
    d.set_item("d0", r.d0)?;
    d.set_item("stopped", r.stopped)?;
    d.set_item("episode_id", r.episode_id)?;
    d.set_item("scene_id", &r.scene_id)?;
    let traj: Vec<[f64; 3]> = r.trajectory.iter().map(|p| p.position).collect();
    d.set_item("trajectory", traj)?;
    Ok(d)
}

/// An observation dict from Python (habitat's sensors stacked by `clash.habitat`, or a
/// `VlnEnv` observation) as clash's `Observation`: `rgb` uint8 `(V, H, W, 3)` and/or `depth`
/// float32 `(V, H, W, 1)`, optional `lidar` float32 `(R,)`, `position` `(3,)` and `heading`.
pub fn observation_from_dict(
    d: &Bound<'_, PyDict>,
    sensors: &SensorConfig,
) -> PyResult<Observation> {
    let position: PyReadonlyArray1<f64> = required(d, "position")?.extract().map_err(|_| {
        errors::value("observation `position` must be a float64 array of shape (3,)")
    })?;
    let p = position
        .as_slice()
        .map_err(|_| errors::value("observation `position` is not contiguous"))?;
    let [x, y, z] = <[f64; 3]>::try_from(p).map_err(|_| {
        errors::value(format!(
            "observation `position` has shape {:?}, not (3,)",
            position.shape()
        ))
    })?;
    let heading: f64 = required(d, "heading")?
        .extract()
        .map_err(|_| errors::value("observation `heading` must be a number (radians)"))?;
    if ![x, y, z, heading].iter().all(|v| v.is_finite()) {
        return Err(errors::value(format!(
            "observation pose ({x}, {y}, {z}, {heading}) is not finite"
        )));
    }
    let pose = Pose::new(Vec3::new(x, y, z), heading);
    let rgb = views_u8(d, "rgb")?;
    let depth = views_f32(d, "depth")?;
    let n = rgb
        .as_ref()
        .map(|v| v.len())
        .or(depth.as_ref().map(|v| v.len()))
        .unwrap_or(0);
    if let (Some(r), Some(dp)) = (&rgb, &depth) {
        if r.len() != dp.len() {
            return Err(errors::value(format!(
                "observation has {} RGB views and {} depth views",
                r.len(),
                dp.len()
            )));
        }
    }
    let mut rgb = rgb.map(|v| v.into_iter());
    let mut depth = depth.map(|v| v.into_iter());
    let views = (0..n)
        .map(|i| View {
            heading_rad: clash_core::wrap_angle_rad(
                heading - std::f64::consts::TAU * i as f64 / n as f64,
            ),
            rgb: rgb.as_mut().and_then(|it| it.next()),
            depth: depth.as_mut().and_then(|it| it.next()),
        })
        .collect();
    let lidar = match d.get_item("lidar")? {
        None => None,
        Some(a) => {
            let a: PyReadonlyArray1<f32> = a.extract().map_err(|_| {
                errors::value("observation `lidar` must be a float32 array of shape (R,)")
            })?;
            let ranges = a
                .as_slice()
                .map_err(|_| errors::value("observation `lidar` is not contiguous"))?
                .to_vec();
            if ranges.iter().any(|r| r.is_nan()) {
                return Err(errors::value("observation `lidar` holds NaN ranges"));
            }
            Some(LidarScan {
                angle_increment_rad: std::f64::consts::TAU / ranges.len().max(1) as f64,
                range_min_m: sensors.lidar.range_min_m,
                range_max_m: sensors.lidar.range_max_m,
                ranges_m: ranges,
            })
        }
    };
    Ok(Observation {
        pose,
        panorama: Panorama { views },
        lidar,
    })
}

fn required<'py>(d: &Bound<'py, PyDict>, key: &str) -> PyResult<Bound<'py, PyAny>> {
    d.get_item(key)?
        .ok_or_else(|| errors::value(format!("observation has no `{key}` (keys: {:?})", keys(d))))
}

fn keys(d: &Bound<'_, PyDict>) -> Vec<String> {
    d.keys().iter().map(|k| k.to_string()).collect()
}

fn views_u8(d: &Bound<'_, PyDict>, key: &str) -> PyResult<Option<Vec<RgbImage>>> {
    let Some(a) = d.get_item(key)? else {
        return Ok(None);
    };
    let a: PyReadonlyArray4<u8> = a.extract().map_err(|_| {
        errors::value(format!(
            "observation `{key}` must be a uint8 array of shape (V, H, W, 3)"
        ))
    })?;
    let s = a.shape();
    if s[3] != 3 || s[1] == 0 || s[2] == 0 {
        return Err(errors::value(format!(
            "observation `{key}` has shape {s:?}, not (V, H, W, 3)"
        )));
    }
    let data = a
        .as_slice()
        .map_err(|_| errors::value(format!("observation `{key}` is not C-contiguous")))?;
    let per = s[1] * s[2] * 3;
    Ok(Some(
        data.chunks_exact(per)
            .map(|c| RgbImage {
                width: s[2],
                height: s[1],
                data: c.to_vec(),
            })
            .collect(),
    ))
}

fn views_f32(d: &Bound<'_, PyDict>, key: &str) -> PyResult<Option<Vec<DepthImage>>> {
    let Some(a) = d.get_item(key)? else {
        return Ok(None);
    };
    let a: PyReadonlyArray4<f32> = a.extract().map_err(|_| {
        errors::value(format!(
            "observation `{key}` must be a float32 array of shape (V, H, W, 1)"
        ))
    })?;
    let s = a.shape();
    if s[3] != 1 || s[1] == 0 || s[2] == 0 {
        return Err(errors::value(format!(
            "observation `{key}` has shape {s:?}, not (V, H, W, 1)"
        )));
    }
    let data = a
        .as_slice()
        .map_err(|_| errors::value(format!("observation `{key}` is not C-contiguous")))?;
    if data.iter().any(|v| v.is_nan()) {
        return Err(errors::value(format!(
            "observation `{key}` holds NaN depths"
        )));
    }
    let per = s[1] * s[2];
    Ok(Some(
        data.chunks_exact(per)
            .map(|c| DepthImage {
                width: s[2],
                height: s[1],
                data_m: c.to_vec(),
            })
            .collect(),
    ))
}
