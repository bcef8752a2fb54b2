"""MuJoCo grinding simulator: physics (``physics.py``), F/T error model (``sensor.py``),
scripted trials (``scenarios.py``) and the ``gfe simulate`` datasets (``datasets.py``).

Submodules are imported on demand so that importing the package does not load MuJoCo.
"""
