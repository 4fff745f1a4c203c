"""Reproduction of the thesis experiments (Sec. 5.4, Tables 5.1 and 6.1): `pushcell experiment`."""
