"""Plants shared by the tests."""

from backlash_mpc import TransferMatrix


def wood_berry() -> TransferMatrix:
    """The Wood–Berry column (minutes), with the feed disturbance channel."""
    return TransferMatrix(
        [[12.8, -18.9], [6.6, -19.4]],
        [[16.7, 21.0], [10.9, 14.4]],
        [[1.0, 3.0], [7.0, 3.0]],
        input_names=["reflux", "steam"],
        output_names=["xd", "xb"],
        disturbance_gain=[[3.8], [4.9]],
        disturbance_tau=[[14.9], [13.2]],
        disturbance_delay=[[8.0], [3.0]],
        disturbance_names=["feed"],
    )


#: The Wood–Berry plant and valves (backlash 0.025 on the steam valve) as a scenario file's
#: [plant], [plant.disturbances] and [valves] tables, for tests that write a scenario.
WOOD_BERRY_TOML = """\
[plant]
sample_time = 1.0
inputs = ["reflux", "steam"]
outputs = ["xD", "xB"]
gain = [[12.8, -18.9], [6.6, -19.4]]
tau = [[16.7, 21.0], [10.9, 14.4]]
delay = [[1.0, 3.0], [7.0, 3.0]]

[plant.disturbances]
names = ["feed"]
gain = [[3.8], [4.9]]
tau = [[14.9], [13.2]]
delay = [[8.0], [3.0]]

[valves]
backlash = [0.0, 0.025]
command_min = [-0.5, -0.5]
command_max = [0.5, 0.5]
"""

#: A tiny scenario on that plant: one strategy, six samples (the bad-input tests' base).
TINY_TOML = (
    'name = "tiny"\n\n'
    + WOOD_BERRY_TOML
    + """
[controller]
prediction_horizon = 5
control_horizon = 1

[simulation]
steps = 6

[strategies]
run = ["standard"]
"""
)
