"""Launching and driving a distributed run: start or join Ray, build the supervised service, the
driver loop, core placement; and ``sagmcs experiment run``'s grid of trials on Ray."""
