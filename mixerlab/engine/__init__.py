"""Engine: the Taichi host side: fields, the step driver, diagnostics and guards."""
