//! `nsb.Logger`: the core MCAP logger ([`nsb_core::log`]) as a Python class.
//!
//! Conversion only: the constructor builds [`LogOptions`] and [`LogMetadata::from_controller`]
//! and calls [`nsb_core::log::Logger::start_with_options`]; [`Logger::push`] converts `q`,
//! `dq` and copies the controller's last core report (no Python `Report` object is created)
//! into the ring with [`LogProducer::push`]; `finish` / `abort` call the writer handle's
//! `finish` / `abort_without_finish` with the GIL released. Errors go through
//! [`crate::errors`] (`Error::Log` is `nsb.LogError`, also an `OSError`).
//!
//! No panic crosses the FFI: the core logger returns errors rather than panicking (a panic of
//! its writer thread comes back from `join` as an `Error::Log`), and pyo3 turns any panic in a
//! method into a Python `PanicException`. Dropping a `Logger` that was not finished (garbage
//! collection) aborts it, as the core's handle does: the file keeps its completed chunks; the
//! join needs no GIL, since the writer thread never touches Python.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Mutex;
use std::time::Duration;

use pyo3::prelude::*;
use pyo3::types::PyDict;

use nsb_core::log::{LogCompression, LogMetadata, LogOptions, LogProducer, LogStats, LogWriterHandle, PushRefused};
use nsb_core::DOF;

use crate::controller::{Controller, Report};
use crate::convert::vector;
use crate::errors::{NsbPyError, NsbResult};

/// Writes one controller's steps to an MCAP file, off the calling thread.
///
/// ``Logger(path, controller, extra=None, *, queue_capacity=4096, chunk_size=65536,
/// flush_interval=0.25, compression="zstd", start_time_ns=0)`` creates ``path`` and writes the
/// header, the metadata record ``nsb`` (robot, TCP, variant, parameters as JSON, nsb version,
/// plus the ``extra`` str → str entries) and three JSON channels with JSON-Schema schemas:
/// ``/nsb/state`` ``{q, dq}``, ``/nsb/command`` ``{tau}`` and ``/nsb/controller`` (every field
/// of the :class:`Report`). Log time is the report's ``time`` in ns (plus ``start_time_ns``).
///
/// Call :meth:`push` after each :meth:`Controller.step`; a writer thread serialises, compresses
/// and writes. Call :meth:`finish` at the end (or use ``with Logger(...) as log:``): without it
/// the file is left as after a crash (completed chunks only, no footer; see :func:`nsb.read_log`).
/// Errors (the file cannot be created or written) raise :class:`LogError`.
#[pyclass(module = "nsb._nsb", name = "Logger")]
pub struct Logger {
    /// `None` once finished or aborted. In a `Mutex` only to make the class `Sync` (the rtrb
    /// producer is `Send` but not `Sync`); `&mut self` methods use `get_mut`, which does not lock.
    producer: Mutex<Option<LogProducer>>,
    /// `None` once finished or aborted.
    writer: Option<LogWriterHandle>,
    /// The counters when the writer stopped.
    final_stats: Option<LogStats>,
    path: PathBuf,
}

fn closed_error(path: &std::path::Path) -> NsbPyError {
    nsb_core::Error::log(format!("{}: the logger is finished or aborted", path.display())).into()
}

fn stats_dict<'py>(py: Python<'py>, stats: &LogStats) -> PyResult<Bound<'py, PyDict>> {
    let dict = PyDict::new(py);
    dict.set_item("pushed", stats.pushed)?;
    dict.set_item("dropped", stats.dropped)?;
    dict.set_item("written", stats.written)?;
    dict.set_item("flushed", stats.flushed)?;
    dict.set_item("chunks", stats.chunks)?;
    dict.set_item("refused", stats.refused)?;
    Ok(dict)
}

fn parse_compression(name: &str) -> NsbResult<LogCompression> {
    match name {
        "zstd" => Ok(LogCompression::Zstd),
        "lz4" => Ok(LogCompression::Lz4),
        "none" => Ok(LogCompression::None),
        other => Err(nsb_core::Error::parameter(
            "compression",
            format!("must be \"zstd\", \"lz4\" or \"none\", got {other:?}"),
        )
        .into()),
    }
}

fn positive_duration(name: &str, seconds: f64) -> NsbResult<Duration> {
    match Duration::try_from_secs_f64(seconds) {
        Ok(d) if !d.is_zero() => Ok(d),
        _ => {
            Err(nsb_core::Error::parameter(name, format!("must be a positive number of seconds, got {seconds}")).into())
        }
    }
}

/// A non-negative integer option named `name`: `TypeError` for a non-integer (or a bool),
/// :class:`ParameterError` for a negative or too large one (the core bounds it further).
fn count_option(name: &str, value: &Bound<'_, PyAny>) -> NsbResult<u64> {
    let type_name = || crate::convert::type_name(value);
    if value.is_instance_of::<pyo3::types::PyBool>() || !value.is_instance_of::<pyo3::types::PyInt>() {
        return Err(NsbPyError::Py(pyo3::exceptions::PyTypeError::new_err(format!(
            "argument `{name}`: expected an int, got {}",
            type_name()
        ))));
    }
    match value.extract::<u64>() {
        Ok(n) => Ok(n),
        Err(_) => {
            Err(nsb_core::Error::parameter(name, format!("must be a non-negative integer below 2⁶⁴, got {value}"))
                .into())
        }
    }
}

/// The `extra` metadata: a mapping of str to str; the `TypeError` names the argument and key.
fn extra_entries(extra: Option<&Bound<'_, PyAny>>) -> NsbResult<BTreeMap<String, String>> {
    let Some(extra) = extra.filter(|e| !e.is_none()) else {
        return Ok(BTreeMap::new());
    };
    let type_error = |what: String| NsbPyError::Py(pyo3::exceptions::PyTypeError::new_err(what));
    let name_of = |o: &Bound<'_, PyAny>| crate::convert::type_name(o);
    let mapping = extra
        .cast::<pyo3::types::PyMapping>()
        .map_err(|_| type_error(format!("argument `extra`: expected a dict of str to str, got {}", name_of(extra))))?;
    let mut entries = BTreeMap::new();
    for item in mapping.items()?.iter() {
        let (key, value): (Bound<'_, PyAny>, Bound<'_, PyAny>) = item.extract()?;
        let key_text: String = key.extract().map_err(|_| {
            type_error(format!(
                "argument `extra`: keys must be str, got {} ({})",
                name_of(&key),
                key.repr().map(|r| r.to_string()).unwrap_or_default()
            ))
        })?;
        let value_text: String = value.extract().map_err(|_| {
            type_error(format!(
                "argument `extra`: the value of {key_text:?} must be str, got {} (convert it with str())",
                name_of(&value)
            ))
        })?;
        entries.insert(key_text, value_text);
    }
    Ok(entries)
}

#[derive(Clone, Copy)]
enum Stop<'a> {
    Finish(&'a str),
    Abort,
}

#[pymethods]
impl Logger {
    #[new]
    #[pyo3(signature = (
        path, controller, extra = None, *, queue_capacity = None, chunk_size = None,
        flush_interval = None, compression = "zstd", start_time_ns = None
    ))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        path: PathBuf,
        controller: PyRef<'_, Controller>,
        extra: Option<&Bound<'_, PyAny>>,
        queue_capacity: Option<&Bound<'_, PyAny>>,
        chunk_size: Option<&Bound<'_, PyAny>>,
        flush_interval: Option<f64>,
        compression: &str,
        start_time_ns: Option<&Bound<'_, PyAny>>,
    ) -> NsbResult<Self> {
        let mut options = LogOptions { compression: parse_compression(compression)?, ..LogOptions::default() };
        if let Some(n) = start_time_ns {
            options.start_time_ns = count_option("start_time_ns", n)?;
        }
        if let Some(n) = queue_capacity {
            // Saturating: anything above usize::MAX is above the core's bound anyway.
            options.queue_capacity = usize::try_from(count_option("queue_capacity", n)?).unwrap_or(usize::MAX);
        }
        if let Some(n) = chunk_size {
            options.chunk_size = count_option("chunk_size", n)?;
        }
        if let Some(s) = flush_interval {
            options.flush_interval = positive_duration("flush_interval", s)?;
        }
        // Bounds (queue, chunk, intervals) are the core's: checked before anything is allocated.
        options.validate()?;
        let mut metadata = LogMetadata::from_controller(&controller.core());
        metadata.extra = extra_entries(extra)?;
        let (producer, writer) = nsb_core::log::Logger::start_with_options(&path, metadata, options)?;
        Ok(Logger { producer: Mutex::new(Some(producer)), writer: Some(writer), final_stats: None, path })
    }

    /// Queues one step: ``source``'s last report (an :class:`Controller`, whose
    /// :attr:`Controller.report` is copied without creating a :class:`Report`, or a
    /// :class:`Report`) with the measured ``q`` and ``dq`` the step was computed from (7 values
    /// each). Never waits for the disk: returns ``False`` — and counts a drop — if the queue was
    /// full. With ``block=True`` it instead waits (GIL released) until the writer has made room,
    /// for simulations that must not lose steps; it still returns ``False`` if the writer failed.
    /// Raises :class:`LogError` after :meth:`finish` or :meth:`abort`.
    #[pyo3(signature = (source, q, dq, *, block = false))]
    fn push(
        &mut self,
        py: Python<'_>,
        source: &Bound<'_, PyAny>,
        q: &Bound<'_, PyAny>,
        dq: &Bound<'_, PyAny>,
        block: bool,
    ) -> NsbResult<bool> {
        let q = vector::<DOF>(q, "q")?;
        let dq = vector::<DOF>(dq, "dq")?;
        let report = if let Ok(controller) = source.cast::<Controller>() {
            *controller.get().core().report()
        } else if let Ok(report) = source.cast::<Report>() {
            report.get().inner
        } else {
            let got = crate::convert::type_name(source);
            return Err(NsbPyError::Py(pyo3::exceptions::PyTypeError::new_err(format!(
                "argument `source`: expected an nsb.Controller or nsb.Report, got {got}"
            ))));
        };
        let path = &self.path;
        let producer = self
            .producer
            .get_mut()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
            .as_mut()
            .ok_or_else(|| closed_error(path))?;
        if block {
            let writer = self.writer.as_ref().ok_or_else(|| closed_error(path))?;
            while producer.free_slots() == 0 && !writer.failed() {
                py.detach(|| std::thread::sleep(Duration::from_micros(100)));
                py.check_signals()?;
            }
        }
        match producer.try_push(&q, &dq, &report) {
            Ok(()) => Ok(true),
            Err(PushRefused::QueueFull) => Ok(false),
            Err(PushRefused::NoStep) => Err(nsb_core::Error::log(format!(
                "{}: push refused: the controller has not stepped since it was created, reset or restored",
                path.display()
            ))
            .into()),
            Err(PushRefused::NotNewer { last, got }) => Err(nsb_core::Error::log(format!(
                "{}: push refused: step {got} is not after step {last}, the last one logged (the same \
                 report again after a failed step, or a new run after reset(): log each run with its \
                 own Logger)",
                path.display()
            ))
            .into()),
        }
    }

    /// Drains the queue, writes the last chunk, the summary and the footer, syncs the file and
    /// stops the writer thread (GIL released while it waits). Returns the counters as a dict:
    /// ``pushed``, ``dropped``, ``written``, ``flushed`` (steps in the file), ``chunks``.
    /// Calling it again returns the same counters. Raises :class:`LogError` if writing failed.
    #[pyo3(signature = (*, status = None))]
    fn finish<'py>(&mut self, py: Python<'py>, status: Option<&str>) -> NsbResult<Bound<'py, PyDict>> {
        let stats = self.stop(py, Stop::Finish(status.unwrap_or(nsb_core::log::STATUS_COMPLETE)))?;
        Ok(stats_dict(py, &stats)?)
    }

    /// Stops the writer as a crash would (for crash-recovery tests): completed chunks stay in
    /// the file, the open chunk and the queue are discarded, no summary or footer is written.
    /// Returns the counters; ``flushed`` is the number of steps the file holds.
    fn abort<'py>(&mut self, py: Python<'py>) -> NsbResult<Bound<'py, PyDict>> {
        let stats = self.stop(py, Stop::Abort)?;
        Ok(stats_dict(py, &stats)?)
    }

    /// The counters now, as :meth:`finish` returns them.
    #[getter]
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let stats = match (&self.writer, &self.final_stats) {
            (Some(writer), _) => writer.stats(),
            (None, Some(stats)) => *stats,
            (None, None) => LogStats::default(),
        };
        stats_dict(py, &stats)
    }

    /// The file being written.
    #[getter]
    fn path(&self) -> PathBuf {
        self.path.clone()
    }

    /// ``True`` once :meth:`finish` or :meth:`abort` has been called.
    #[getter]
    fn closed(&self) -> bool {
        self.writer.is_none()
    }

    fn __enter__(slf: Bound<'_, Self>) -> Bound<'_, Self> {
        slf
    }

    /// Finishes the log (also when the block raised: the run's end status is then
    /// ``interrupted: <exception type>``, which :func:`nsb.read_log` reports); never suppresses
    /// the exception.
    #[pyo3(signature = (exc_type = None, _exc_value = None, _traceback = None))]
    fn __exit__(
        &mut self,
        py: Python<'_>,
        exc_type: Option<&Bound<'_, PyAny>>,
        _exc_value: Option<&Bound<'_, PyAny>>,
        _traceback: Option<&Bound<'_, PyAny>>,
    ) -> NsbResult<bool> {
        let status = match exc_type.filter(|t| !t.is_none()) {
            Some(t) => format!("interrupted: {}", t.getattr("__name__").map(|n| n.to_string()).unwrap_or_default()),
            None => nsb_core::log::STATUS_COMPLETE.to_string(),
        };
        self.stop(py, Stop::Finish(&status))?;
        Ok(false)
    }

    fn __repr__(&self) -> String {
        let state = if self.writer.is_some() { "open" } else { "closed" };
        format!("Logger(path={:?}, {state})", self.path.display().to_string())
    }
}

impl Logger {
    fn stop(&mut self, py: Python<'_>, how: Stop<'_>) -> NsbResult<LogStats> {
        let Some(writer) = self.writer.take() else {
            return Ok(self.final_stats.unwrap_or_default());
        };
        let producer = self.producer.get_mut().unwrap_or_else(|poisoned| poisoned.into_inner()).take();
        let result = py.detach(move || match how {
            Stop::Finish(status) => writer.finish_with_status(status),
            Stop::Abort => writer.abort_without_finish(),
        });
        let stats = match (&result, producer) {
            (Ok(stats), _) => *stats,
            (Err(_), Some(producer)) => producer.stats(),
            (Err(_), None) => LogStats::default(),
        };
        self.final_stats = Some(stats);
        Ok(result?)
    }
}
