"""The floor every other room stands on: the range rules of every setting (rules), atomic file writes, fault points for
the integrity tests, CSV tables a killed writer may have torn, the package's warning class and its version.
"""
