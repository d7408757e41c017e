"""The report (``oscar-report``): reads run dirs only, through :mod:`oscar_torchrl.train.run_files`."""
