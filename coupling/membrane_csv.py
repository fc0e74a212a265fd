"""The columns of a membrane samples file (membrane_<step>.csv, README "Outputs"): written by
coupling.fields.interface.MembraneField.write_csv, read by studies.crosscheck (from any code) and studies.spectrum."""

COLUMNS = ("x_um", "y_um", "z_um", "nx", "ny", "nz", "jump_re_V", "jump_im_V", "fx_Pa", "fy_Pa", "fz_Pa")
CSV_HEADER = ",".join(COLUMNS)
