"""The bim_writer stage."""
