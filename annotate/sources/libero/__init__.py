"""LIBERO: robomimic-style HDF5 demos, replayed in the LIBERO simulator for boxes and pixels."""
