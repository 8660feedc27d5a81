"""Studies: many runs at once: sweeps and ensembles on Dask, the speed-against-error study, the hard cases."""
