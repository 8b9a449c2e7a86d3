"""Recipes: the model of one experiment file (`model.py`), its loading and expansion into cases
(`load.py`), its checks against a dataset (`check.py`), a case's layout and codec
(`case_layout.py`), and a recipe written from a dataset (`new.py`)."""
