"""The certifier: CasADi export, falsification, dense grid, interval proof, statistical check, reports."""
