"""The bundled data files, installed with the package as ``selfosc_params`` (pyproject.toml maps it here).

``vehicles/<name>.toml`` are the companion's vehicle profiles (selfosc_mav.config), ``sim/<name>.toml`` the
simulator's plant profiles (sim.profile), ``sim-defaults.parm`` the simulator's default parameter table. Both
sides read them through ``importlib.resources``, so an installed wheel finds them as a checkout does; no code
lives here.
"""
