//! The store from Python: `upload` and `download` run `lfrl_cloud`'s
//! [`plan_upload`](lfrl_cloud::plan_upload) and
//! [`download_generation`](lfrl_cloud::download_generation), the code of `lfrl upload` and
//! `lfrl download`, with the GIL released while files and the store are read and written.
//!
//! Errors are the CLI's messages (in Python's words: `store`, `robot`, `generation=None`):
//! `OSError` for a file that cannot be read or written, `FileExistsError` for an output kept,
//! `ValueError` for a model or an argument that is refused, `lfrl.StoreError` for the store's
//! failures (not a store, unreachable, no such generation, a corrupt object).

use std::path::PathBuf;

use lfrl_cloud::{Generation, PrivateUpload, TransferError, Wording};
use pyo3::exceptions::{PyException, PyFileExistsError, PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

pyo3::create_exception!(
    _lfrl,
    StoreError,
    PyException,
    "A model store failed or refused a request: not a store, unreachable, no such generation, a corrupt object."
);

/// A transfer error as a Python exception, with its message.
fn to_py(error: TransferError) -> PyErr {
    let message = error.to_string();
    match error {
        TransferError::Unreadable { .. } => PyOSError::new_err(message),
        TransferError::NoGeneration { .. } | TransferError::MissingGeneration { .. } => StoreError::new_err(message),
        TransferError::Store(lfrl_cloud::Error::Address { .. } | lfrl_cloud::Error::InvalidKey(_)) => {
            PyValueError::new_err(message)
        }
        TransferError::Store(_) => StoreError::new_err(message),
        _ => PyValueError::new_err(message),
    }
}

/// Uploads the private models `paths` to the store at `store` (a folder, created if missing,
/// `file:///path`, or `s3://bucket/prefix` with the `AWS_*` variables), recording `robot` in
/// their lineage when given. Every file is checked, against each other and the store, before
/// any is written. Returns one dict per file: `file`, `key`, `sha256`, `new`, `robot`,
/// `robot_not_recorded`, `repaired`, `lifted` (as `lfrl upload --json`), and `store`.
#[pyfunction]
#[pyo3(signature = (paths, store, *, robot = None))]
pub fn upload<'py>(
    py: Python<'py>,
    paths: Vec<PathBuf>,
    store: String,
    robot: Option<String>,
) -> PyResult<Vec<Bound<'py, PyDict>>> {
    if paths.is_empty() {
        return Err(PyValueError::new_err("no model to upload: give at least one file"));
    }
    if let Some(robot) = &robot {
        lfrl_cloud::parse_robot(robot).map_err(|reason| PyValueError::new_err(format!("robot: {reason}")))?;
    }
    let (url, records) = py
        .detach(|| {
            let mut uploads = Vec::new();
            for path in &paths {
                uploads.push(PrivateUpload::read(path, robot.as_deref(), Wording::PYTHON)?);
            }
            lfrl_cloud::plan_upload(&store, uploads, Wording::PYTHON)?.run(|_| {})
        })
        .map_err(to_py)?;
    records
        .iter()
        .map(|record| {
            let dict = PyDict::new(py);
            dict.set_item("file", &record.file)?;
            dict.set_item("key", &record.key)?;
            dict.set_item("sha256", &record.sha256)?;
            dict.set_item("new", record.new)?;
            dict.set_item("robot", &record.robot)?;
            dict.set_item("robot_not_recorded", &record.robot_not_recorded)?;
            dict.set_item("repaired", &record.repaired)?;
            dict.set_item("lifted", record.lifted)?;
            dict.set_item("store", &url)?;
            Ok(dict)
        })
        .collect()
}

/// Downloads generation `generation` (None: the latest; 1 is 1G) of the store at `store` to
/// `out` (None: `<N>G.st` in the current folder), as stored, once it is checked (it loads, every value finite, and is that generation's
/// shared model). `out`'s folder must exist; an existing file is kept (`FileExistsError`)
/// unless `overwrite`; the file is written to a temporary file and renamed. Returns a dict:
/// `store`, `generation`, `key`, `sha256` (of the tensors), `out`.
#[pyfunction]
#[pyo3(signature = (store, out = None, *, generation = None, overwrite = false))]
pub fn download<'py>(
    py: Python<'py>,
    store: String,
    out: Option<PathBuf>,
    generation: Option<i64>,
    overwrite: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let which = match generation {
        None => Generation::Latest,
        Some(n) => Generation::Number(u32::try_from(n).ok().filter(|&n| n >= 1).ok_or_else(|| {
            PyValueError::new_err(format!("generation is a number from 1 (1G) or None for the latest, got {n}"))
        })?),
    };
    if let Some(out) = &out {
        check_out(out, overwrite)?;
    }
    let (url, fetched) = py
        .detach(|| {
            lfrl_cloud::check_lasting(&store, Wording::PYTHON)?;
            let store = lfrl_cloud::Store::open(&store)?;
            let fetched = lfrl_cloud::download_generation(&store, which, Wording::PYTHON)?;
            Ok((store.url().to_string(), fetched))
        })
        .map_err(to_py)?;
    let out = match out {
        Some(out) => out,
        None => {
            let out = PathBuf::from(format!("{}G.st", fetched.generation));
            check_out(&out, overwrite)?;
            out
        }
    };
    py.detach(|| lfrl_sim::write_atomic(&out, &fetched.bytes))
        .map_err(|error| PyOSError::new_err(format!("cannot write {}: {error}", out.display())))?;
    let dict = PyDict::new(py);
    dict.set_item("store", url)?;
    dict.set_item("generation", fetched.generation)?;
    dict.set_item("key", fetched.key.to_string())?;
    dict.set_item("sha256", fetched.model.tensor_sha256())?;
    dict.set_item("out", out)?;
    Ok(dict)
}

/// `out` can take the download: not a folder, in an existing folder, and kept when it exists
/// unless `overwrite` (a symlink counts as its target).
fn check_out(out: &std::path::Path, overwrite: bool) -> PyResult<()> {
    if out.file_name().is_none() {
        return Err(PyValueError::new_err(format!("out {:?} is not a file name", out.display().to_string())));
    }
    if out.is_dir() {
        return Err(PyValueError::new_err(format!("out {} is a folder; give a file name", out.display())));
    }
    let folder = out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(std::path::Path::new("."));
    if !folder.is_dir() {
        return Err(PyOSError::new_err(format!(
            "out {}: folder {} does not exist; make it first",
            out.display(),
            folder.display()
        )));
    }
    if !overwrite && std::fs::metadata(out).is_ok() {
        return Err(PyFileExistsError::new_err(format!(
            "out {} already exists; give a new file name, or overwrite=True to replace it",
            out.display()
        )));
    }
    Ok(())
}
