"""Index layout of the packed arrays the compiled kernels share.

The kernels in :mod:`softpneu.model`, :mod:`softpneu.plant` and
:mod:`softpneu.controllers` take plain float64 arrays so that numba can compile
them; these module-level integers name the slots. Numba treats them as
compile-time constants.
"""

# --- model parameters (Params.to_array) ---------------------------------------
N = 0  # number of bending links n
MT = 1  # total mass m_T
LT = 2  # total length l_T
K = 3  # joint stiffness k
D0 = 4  # linear damping D0
D1 = 5  # quadratic damping D1 (D = D0 + D1 q'^2 per joint)
AREA = 6  # chamber cross-section A
RAD = 7  # chamber centroid distance r
V0 = 8  # dead volume V0
RST = 9  # R_s * T
PATM = 10  # atmospheric pressure
PSUP = 11  # supply pressure P0
EXH_MODEL = 12  # 0 constant outflow (Assumption 4), 1 orifice
EXH_FLOW = 13  # constant exhaust outflow delta'
EXH_C = 14  # orifice conductance (outflow = C * P * psi)
UMIN = 15  # smallest flow command
UMAX = 16  # largest flow command (valve maximum)
ACT = 17  # actuator: 0 ideal flow, 1 servo needle valve, 2 pressure regulator
VALVE_C0 = 18  # needle valve conductance at full opening
RHO0 = 19  # gas density at supply
SLEW = 20  # servo slew rate, full range per second
DEADBAND = 21  # servo dead band, fraction of full range
REG_TAU = 22  # pressure regulator time constant
F0 = 23  # tip force along the rest axis
TIP_MASS = 24  # tip mass m0
SELF_WEIGHT = 25  # 1: include the links' weight
GRAV = 26  # gravitational acceleration
SIG_AMP = 27  # amplitude of the time-varying disturbance sigma
SIG_FREQ = 28  # frequency of sigma, Hz
SPATIAL = 29  # 0 planar (one chamber), 1 spatial (two chambers, (48))
PHI_REG = 30  # regularising gauge pressure in the orientation map (1)
CRIT = 31  # critical pressure ratio b (0.528 for air)
EXH_BAND = 32  # pressure band above Patm over which a vent fades out
PHI_TAU = 33  # time constant of the bending-plane orientation
VALVE2_SCALE = 34  # conductance of valve 2 relative to valve 1 (two needle valves that differ)
DEADBAND2 = 35  # dead band of servo 2 (its valve's friction), fraction of full range
NPAR = 36

# --- measurement vector y (what a rig measures) -------------------------------
Y_T = 0
Y_THETA = 1
Y_GAMMA = 2
Y_THETA_DOT = 3
Y_GAMMA_DOT = 4
Y_P1 = 5
Y_P2 = 6
Y_P3 = 7
NY = 8

# --- setpoint vector -------------------------------------------------------------
SP_THETA = 0
SP_GAMMA = 1

# --- sizes -------------------------------------------------------------------------
NEST = 8  # estimate slots a controller may fill for logging
NCS = 8  # controller internal state slots
