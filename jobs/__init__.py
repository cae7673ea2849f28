"""Example jobs shipped with ergoplan."""
