"""The digital twin: the robots' own firmware (ergofw) in closed loop with simulated bodies."""
