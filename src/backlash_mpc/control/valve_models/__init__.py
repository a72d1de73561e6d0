"""Valve models as parts of the MPC's problem: each one file, contributing its blocks to the
QP's description (:class:`~..problem.QPDescription`), its per-step parameters, how the
command and the position are read from a solution, and its part of the compiled step.

- :mod:`.base`: the interface (:class:`~.base.ValveModel`) and the ideal valve (none).
- :mod:`.deadband`: the paper's dead-band moves, each encoding (the MIQP MPC's).
- :mod:`.play`: the play operator in the prediction (the hybrid MPC's).
- :mod:`.stiction`: the stiction rule in the prediction (the hybrid MPC's for sticky valves).

The package imports none of them here (the controllers import the one they use).
"""
