"""FMPy (PyPI), a co-simulation master we did not write, on the crane FMU
that `rtg-plant-sim export-fmu` packages: validate it, then simulate it
open loop with a recorded input and write its trajectory.

    python fmpy_crane.py CRANE.fmu NATIVE.csv OUT.csv

NATIVE.csv is `rtg-plant-sim simulate --input`'s output for the same
scenario: its trolley positions and rope length are the FMU's inputs. The
plant holds each sample period's setpoint (zero-order hold), so the input
signal here is flat around each sample instant (a quarter period either
side): FMPy interpolates Real inputs linearly, and a flat stretch makes the
value it applies at a communication point exact whatever the last bit of
its time. The positions of period k are those the native plant reached at
its end (an ideal servo is where it is told: row k + 1), the rope length
that of the period's start.
"""

import sys

import numpy as np
from fmpy import simulate_fmu
from fmpy.validation import validate_fmu

fmu, native_csv, out_csv = sys.argv[1:4]

problems = validate_fmu(fmu)
if problems:
    print("validate_fmu:", *problems, sep="\n  ")
    sys.exit(2)
print("validate_fmu: no problems")

native = np.genfromtxt(native_csv, delimiter=",", names=True)
t = native["time_s"]
period = t[1] - t[0]
periods = len(t) - 1
rows = []
for k in range(periods):
    x1 = native["skew_position_1_m"][k + 1]
    x2 = native["skew_position_2_m"][k + 1]
    rope = native["rope_length_m"][k]
    for at in ([t[k]] if k == 0 else [t[k] - period / 4]) + [t[k] + period / 4]:
        rows.append((at, x1, x2, rope, 0.0))
signals = np.array(
    rows,
    dtype=[
        ("time", np.float64),
        ("skew_position_1_m", np.float64),
        ("skew_position_2_m", np.float64),
        ("rope_length_m", np.float64),
        ("disturbance_torque_nm", np.float64),
    ],
)
result = simulate_fmu(
    fmu,
    start_time=0.0,
    stop_time=t[-1],
    step_size=period,
    output_interval=period,
    input=signals,
    output=["twist_angle_rad", "twist_rate_rad_s"],
    fmi_type="CoSimulation",
)
with open(out_csv, "w") as out:
    out.write("time_s,twist_angle_rad,twist_rate_rad_s\n")
    for row in result:
        out.write(",".join(repr(float(row[n])) for n in ("time", "twist_angle_rad", "twist_rate_rad_s")) + "\n")
print(f"FMPy: {len(result)} communication points")
