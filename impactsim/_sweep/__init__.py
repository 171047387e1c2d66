"""Sweeps over parameter grids: blocks on every device, xarray and Zarr, Dask."""
