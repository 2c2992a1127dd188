"""Calibration of material parameters against measurements (Sec. III.E, IV.A).

========================  ===========================================================
module                    holds
========================  ===========================================================
:mod:`.data`              the measurement tables: CSV format, validation,
                          :class:`Dataset`, :func:`load_dataset`, :class:`DataError`
:mod:`.models`            the model of each kind of table (:data:`MODELS`), their
                          residuals (:func:`dataset_residuals`)
:mod:`.wave_model`        the travelling waves of the wave tables
                          (:class:`~.wave_model.WaveModel` on a
                          :class:`~.wave_model.WaveMesh`; not loaded by this package)
:mod:`.fit`               :func:`calibrate` (weighted least squares),
                          :class:`CalibrationResult` and its statistics
:mod:`.log`               :class:`~.log.EvaluationLog`, the file a resumable fit appends to
========================  ===========================================================
"""

from .data import (
    DATA_KINDS,
    MAX_CSV_BYTES,
    WAVE_CONDITIONS,
    WAVE_TARGETS,
    DataError,
    Dataset,
    TableFormat,
    load_dataset,
    read_csv_rows,
)
from .fit import (
    DEFAULT_BOUNDS,
    PARAMETERS,
    CalibrationResult,
    calibrate,
    check_fluid_law,
    check_mixing,
)
from .log import EvaluationLog
from .models import MODELS, WAVE_PENALTY, TableModel, dataset_residuals, model_of, wave_jacobian

__all__ = ["DataError", "Dataset", "TableFormat", "load_dataset", "read_csv_rows",
           "MAX_CSV_BYTES", "DATA_KINDS", "WAVE_TARGETS", "WAVE_CONDITIONS", "calibrate",
           "CalibrationResult", "check_fluid_law", "check_mixing", "PARAMETERS", "DEFAULT_BOUNDS",
           "EvaluationLog", "MODELS", "TableModel", "model_of", "dataset_residuals",
           "wave_jacobian", "WAVE_PENALTY"]
