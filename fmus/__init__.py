"""Plant model definitions (data files); built FMUs go to fmus/build/."""
