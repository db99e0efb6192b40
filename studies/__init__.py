"""Studies: scripts that run the workbench through its public API."""
