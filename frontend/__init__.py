"""What people see: the wizard (viser, Python) and the dashboard (a web page)."""
