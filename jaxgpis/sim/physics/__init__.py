"""The MuJoCo / MJX physics side of the simulation (needs the ``sim`` extra)."""
