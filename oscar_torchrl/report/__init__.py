"""The report (``oscar-report``, described in its ``__main__``): reads run dirs only, through
:mod:`oscar_torchrl.run_files`, the run dir's schema."""
