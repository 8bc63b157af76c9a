"""Global server: the session controller, sync health and the ``oms`` command line."""
