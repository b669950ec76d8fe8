"""The compass-gait mechanics: :mod:`.params` (``ModelParams``), :mod:`.kinematics`
(coordinates, Poincaré state <-> joint state), :mod:`.dynamics` (Eq. 2.1-2.13), :mod:`.impact`
(push-off and plastic heel strike), :mod:`.appendix` (switches that reproduce the appendix
code's mechanics) and :mod:`.fastmath` (vectorisable sin/cos)."""


__all__ = ["appendix", "dynamics", "fastmath", "impact", "kinematics", "params"]
