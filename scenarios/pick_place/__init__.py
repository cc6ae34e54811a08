"""Pick and place with a 7-DOF Franka Emika Panda (paper Section V-B).

Modules (imported explicitly, so that importing ``actions`` does not pull in
MuJoCo):

- ``arm``: the Panda in MJCF from Franka's DH table, and a checked loader;
- ``scene``: world / rollout models, sensor names, ``sensor_layout``;
- ``cases``: vanilla / shelf / table start configurations, the stick script;
- ``observer``: the symbolic observers reach / hold / preplace / placed;
- ``costs``: the M3P2I running costs and ``build_cost``;
- ``geometry``: vectorised quaternion / distance helpers;
- ``actions``: the AIP action templates.
"""
