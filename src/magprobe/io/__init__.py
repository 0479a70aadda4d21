"""Input/output: the run log (HDF5, written as the run goes; CSV import) and recordings."""

from .recording import Recording, read_recording, write_recording_csv
from .runlog import (
    DEFAULT_FIELDS,
    FieldSpec,
    Flags,
    RunData,
    RunLog,
    RunLogError,
    RunLogWarning,
    load_csv,
    load_hdf5,
    nan_runs,
)

__all__ = ["DEFAULT_FIELDS", "FieldSpec", "Flags", "Recording", "RunData", "RunLog",
           "RunLogError", "RunLogWarning", "load_csv", "load_hdf5", "nan_runs",
           "read_recording", "write_recording_csv"]
