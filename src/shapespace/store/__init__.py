"""Files of the pipeline: atomic writes, ``.npz`` / JSON without pickle, and the resumable
stage machinery every directory of results is built with (``stages``).

- ``atomic``  write to a temporary file beside the target, then rename
- ``files``   reading ``.npz`` and JSON with one-line errors, resumable chunked loops
- ``stages``  the stage table, its hashes, the stage directory and its runner
"""

from shapespace.store.atomic import atomic_open, write_bytes, write_json, write_npz
from shapespace.store.files import (
                                    load_npz,
                                    open_manifest,
                                    prepare_output_dir,
                                    prepare_output_file,
                                    read_json,
                                    read_manifest,
                                    resumable_chunks,
)
from shapespace.store.stages import (
                                     Stage,
                                     StageDir,
                                     StageManifest,
                                     StageRecord,
                                     StageRun,
                                     StageTable,
                                     json_hash,
                                     run_stages,
)

__all__ = ["Stage", "StageDir", "StageManifest", "StageRecord", "StageRun", "StageTable", "atomic_open", "json_hash",
           "load_npz", "open_manifest", "prepare_output_dir", "prepare_output_file", "read_json", "read_manifest",
           "resumable_chunks", "run_stages", "write_bytes", "write_json", "write_npz"]
