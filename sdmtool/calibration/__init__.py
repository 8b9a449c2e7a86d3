"""The declared calibrations (`make calibrate`): the simulator's fitted figures (`simulator.py`)
and the manipulation unit (`unit.py`). Above the experiments they run."""
