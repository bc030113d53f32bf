"""The robot and the paper's task, independent of any physics engine's batching: the robot
models (`robot`, `robot_v4`), its world as MJCF (`world`), what its sensors read (`measure`),
the state grid (`spec`), the reward (eqs. 3-5, `reward`), one decision step (`task`), the
random stairs (`randomize`) and the device layout (`distributed`). Imports only `io`."""
