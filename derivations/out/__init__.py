"""Generated output of `nec derive` (a package only so that installs ship the files)."""
