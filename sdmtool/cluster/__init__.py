"""Sweeps and sharded memories on a Dask cluster (`scheduler.py`): the scheduler address, the
executor, the workers' memory check and the dataset upload (docs/cluster.md)."""
