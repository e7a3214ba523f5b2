"""Pure NumPy numerical core of the CDL closed loop: no FMI, no files.

Modules use the paper's symbols; each function names the paper's equation label.
"""
