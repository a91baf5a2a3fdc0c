"""PX4-like MAVLink mock: simulated lander (system 1) and carrier (system 2) over UDP.

Modules: :mod:`.vehicle` (6-DoF sim + PX4-like attitude control, pure numerics), :mod:`.contact`
(touchdown / crash), :mod:`.carrier` (carrier kinematics), :mod:`.telemetry` (PX4-convention
message builders), :mod:`.px4_behaviour` (sans-I/O protocol behaviour), :mod:`.server` (UDP edge),
:mod:`.cli` (``avc-lander mock``). Nothing heavy is imported here.
"""
