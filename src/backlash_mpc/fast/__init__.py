"""The compiled fast path: DAQP's C API, the numba step kernel and the packing of its data.

Knows the solver's workspace, never the controllers: nothing here imports
:mod:`backlash_mpc.control`."""
