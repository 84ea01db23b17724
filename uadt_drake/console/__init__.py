"""The browser console: the surgeon's side of the simulation in a web page (see server.py)."""
