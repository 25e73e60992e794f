"""Is it right? torchsph against an experiment (Martin & Moyce), SPlisHSPlasH, LagrangeBench and the spec's
decisions (stress form, shear rates); datagen against concurrent runs into one folder."""
