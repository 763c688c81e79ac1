"""The bundled problems, installed with the toolkit as this package.

Each module defines ``make_problem(**overrides)``; :mod:`toolkit.problem.registry` loads them by
file name (``toolkit solve fetch_reach``), so this folder is also where a new bundled problem goes.
"""
