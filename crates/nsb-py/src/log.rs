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

use nsb_core::log::{LogCompression, LogMetadata, LogOptions, LogProducer, LogStats, LogWriterHandle};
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

#[derive(Clone, Copy)]
enum Stop {
    Finish,
    Abort,
}

#[pymethods]
impl Logger {
    #[new]
    #[pyo3(signature = (
        path, controller, extra = None, *, queue_capacity = None, chunk_size = None,
        flush_interval = None, compression = "zstd", start_time_ns = 0
    ))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        path: PathBuf,
        controller: PyRef<'_, Controller>,
        extra: Option<BTreeMap<String, String>>,
        queue_capacity: Option<usize>,
        chunk_size: Option<u64>,
        flush_interval: Option<f64>,
        compression: &str,
        start_time_ns: u64,
    ) -> NsbResult<Self> {
        let mut options =
            LogOptions { compression: parse_compression(compression)?, start_time_ns, ..LogOptions::default() };
        if let Some(n) = queue_capacity {
            if n == 0 {
                return Err(nsb_core::Error::parameter("queue_capacity", "must be > 0").into());
            }
            options.queue_capacity = n;
        }
        if let Some(n) = chunk_size {
            if n == 0 {
                return Err(nsb_core::Error::parameter("chunk_size", "must be > 0").into());
            }
            options.chunk_size = n;
        }
        if let Some(s) = flush_interval {
            options.flush_interval = positive_duration("flush_interval", s)?;
        }
        let mut metadata = LogMetadata::from_controller(&controller.inner);
        metadata.extra = extra.unwrap_or_default();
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
        let report = if let Ok(controller) = source.cast::<Controller>() {
            *controller.try_borrow().map_err(PyErr::from)?.inner.report()
        } else if let Ok(report) = source.cast::<Report>() {
            report.get().inner
        } else {
            let got = source.get_type().name().map(|n| n.to_string()).unwrap_or_default();
            return Err(NsbPyError::Py(pyo3::exceptions::PyTypeError::new_err(format!(
                "argument `source`: expected an nsb.Controller or nsb.Report, got {got}"
            ))));
        };
        let q = vector::<DOF>(q, "q")?;
        let dq = vector::<DOF>(dq, "dq")?;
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
        Ok(producer.push(&q, &dq, &report))
    }

    /// Drains the queue, writes the last chunk, the summary and the footer, syncs the file and
    /// stops the writer thread (GIL released while it waits). Returns the counters as a dict:
    /// ``pushed``, ``dropped``, ``written``, ``flushed`` (steps in the file), ``chunks``.
    /// Calling it again returns the same counters. Raises :class:`LogError` if writing failed.
    fn finish<'py>(&mut self, py: Python<'py>) -> NsbResult<Bound<'py, PyDict>> {
        let stats = self.stop(py, Stop::Finish)?;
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

    /// Finishes the log (also when the block raised); never suppresses the exception.
    #[pyo3(signature = (_exc_type = None, _exc_value = None, _traceback = None))]
    fn __exit__(
        &mut self,
        py: Python<'_>,
        _exc_type: Option<&Bound<'_, PyAny>>,
        _exc_value: Option<&Bound<'_, PyAny>>,
        _traceback: Option<&Bound<'_, PyAny>>,
    ) -> NsbResult<bool> {
        self.stop(py, Stop::Finish)?;
        Ok(false)
    }

    fn __repr__(&self) -> String {
        let state = if self.writer.is_some() { "open" } else { "closed" };
        format!("Logger(path={:?}, {state})", self.path.display().to_string())
    }
}

impl Logger {
    fn stop(&mut self, py: Python<'_>, how: Stop) -> NsbResult<LogStats> {
        let Some(writer) = self.writer.take() else {
            return Ok(self.final_stats.unwrap_or_default());
        };
        let producer = self.producer.get_mut().unwrap_or_else(|poisoned| poisoned.into_inner()).take();
        let result = py.detach(move || match how {
            Stop::Finish => writer.finish(),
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
