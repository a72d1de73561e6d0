"""The compiled step's calling convention, shared by the kernel (:mod:`.kernel`), the
packing (:mod:`.layout`) and the controllers that read its flags."""

from __future__ import annotations

# flags the kernel returns besides DAQP's own
NOT_FINITE_INPUT = -1000  # measurement or setpoint not finite: nothing done, numpy path reports
NOT_FINITE_POINT = -1001  # DAQP's point not finite: hold
UPDATE_FAILED = -1002  # DAQP refused the update (its data check): hold

# layout of the integer parameters (the backlash inputs' j, up, down follow, nb each)
I_Y0, I_R0, I_LO0, I_HI0, I_CLAMP, I_M, I_N, I_X0, I_EXT0, I_NB, I_S0, I_HAS_S = range(12)
I_UPDATE, I_SOLVE, I_WORK, I_QP, I_RES, I_MASK = range(12, 18)
I_FVAL, I_TIME, I_FLAG, I_ITER, I_NODES, I_CONST0, I_NCONST, I_BINARY, I_MOVES = range(18, 27)
I_NVR, I_F_FLTS, I_F_X, I_F_TMP = range(27, 31)  # rows of K that change; offsets into F
N_INTS = 31
# after the integers: the backlash inputs' j, up, down (nb each), then the rows of K that change
# the float parameters: eps0, then move_max (m), cu_min (2m), cu_max (2m), d̂ of each backlash input
