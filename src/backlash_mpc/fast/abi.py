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
I_ROWS = 31  # where the rows of K that change start in the integers
I_SEARCH = 32  # 1: our best-first search (:func:`.bnb.search`) instead of DAQP's own
I_AB = 33  # where the state update's block starts in the integers (see below)
N_INTS = 34
# after the integers: the controller's backlash block, the rows of K that change, then the
# state update's block: the number of nonzeros of [A B] it sums, then their rows and their
# columns (row by row, in the order of the columns; their values follow K's rows in ``mats``),
# or −1: ``[A B]`` itself there, its product by BLAS. The
# float parameters: eps0, then move_max (m), cu_min (2m), cu_max (2m), the backlash floats.
#
# The MPC / MIQP kernel's blocks: the backlash inputs' j, up, down (nb each); d̂ per input.
# The hybrid kernel's (HYB_* offsets into its integer block): whether the kernel tracks the
# valve state itself (1) or θ's extras arrive filled (0), the number of binaries, then per
# backlash valve j, the first move's up and down binaries (nb each), each valve's commands
# (M per valve, valve-major) and the binaries' indices. Its floats: ε of the gap, then d̂,
# c_min and c_max per backlash valve (nb each).
HYB_TRACK, HYB_NBIN, HYB_VALVES = 0, 1, 2
# The stiction kernel's (STI_*): as the hybrid's, with whether a stuck move sends the planned
# command (pre-loading it within the band) before the valves; its floats: ε of the gap, then
# f̂_s, c_min, c_max, f̂_d and the margin μ per sticky valve (nb each).
STI_TRACK, STI_NBIN, STI_PRELOAD, STI_VALVES = 0, 1, 2, 3

# Our branch and bound's integers (``sI``; :mod:`.search` packs them): the relaxation's DAQP
# workspace (update and solve functions, workspace, problem, result), its result's exit flag,
# objective, iterations and solve time (indices into the result as int32 / float64), the
# numbers of binaries, bounds and variables, the node capacity, the order of ties, DAQP's
# working-set calls and fields, the settings (the root's rounding, the branching rule), then
# the binaries' indices (nb), then the heap, the nodes' sequence numbers and the free list
# (cap each). Its floats (``sF``): the integrality tolerance, the pruning's relative
# tolerance, ε per binary (nb), then the node's lower and upper bounds (what DAQP reads), the
# relaxation's point (what DAQP writes), the nodes' keys (cap), the pseudo-costs (per binary:
# the sum and count of the down branches' gains per unit moved, then the up branches': 4 nb,
# kept from search to search), per node how far its branching moved its binary (cap), the
# relaxation's linear term (what DAQP reads: the step's, the binaries' raised by δ) and δ per
# binary (nb; the relaxation's regularisation is the problem's less δ, see :mod:`.search`).
S_UPDATE, S_SOLVE, S_WORK, S_QP, S_RES, S_FLAG, S_FVAL, S_ITER, S_TIME = range(9)
S_NB, S_NALL, S_NV, S_CAP, S_TIES = range(9, 14)
S_CLEANUP, S_ADD, S_NACTIVE, S_SING = range(14, 18)  # DAQP's working-set calls and fields
S_FVB = 18  # the objective bound's index in DAQP's settings (as float64s)
S_ROOT = 19  # the root's rounding (1: its incumbent, then best first; 0: none)
S_BRANCH = 20  # the branching rule (0: the first fractional; 1: pseudo-costs once best first)
S_REMOVE = 21  # DAQP's daqp_remove_constraint
S_RESTORE = 22  # a jump's working set: 0 rebuilt after the common start; 1 by the difference
S_PLUNGE = 23  # a near child explored next when its bound is within this % of the gap (0: never)
S_WARM = 24  # (written by the search) its nodes solved from their parent's working set as DAQP held it
S_BINS = 25
SF_INT_TOL, SF_REL_TOL, SF_EPS = range(3)  # (ε: nb of them, then the bounds)
