"""The operator's and analyst's tools, off the flight path: the control-socket client, the
demo, motor identification (eqs. 82–83 from a thrust stand), replay of flight logs (and
``--rerun`` through the controller), their summary and plots, Monte-Carlo sweeps and gain
tuning.

May import anything but the daemon and the CLI: a tool talks to a running daemon over its
socket, or starts one as a process (tests/test_architecture.py).
"""
