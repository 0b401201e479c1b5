"""How results are written: JSON (numpy to plain Python, NaN to null) and the figure helpers every plot uses."""
