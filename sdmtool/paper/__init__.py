"""The paper's reference (Jockel, Mendes et al., ICDL 2009), shipped inside the package: its modes,
the activation designs' default k, and its Table IV (`reference.py`, `table4.csv`). Low in the
stack, so the recipes and the reports read the same constants without importing each other."""
