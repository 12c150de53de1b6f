"""Processing at scale: one plan of plain tasks, several executors, part files merged atomically.

- ``tasks``: a task is (session path, rig, trigger range); ``run_task`` runs one inside a
  worker (it opens the session read-only itself: h5py objects cannot be pickled) and writes
  its own part file atomically.
- ``manifest``: what a run's output directory was made with (params hash); resume or refuse.
- ``executors``: inline (in this process), a local process pool (the default), a Dask cluster.
- ``run``: plan -> skip finished parts -> execute with bounded retries -> merge per session ->
  after-merge hooks (per session, e.g. cross-view fusion) -> results files.
- ``follow``: process a session while the daemon writes it (SWMR), at idle CPU priority.
"""
