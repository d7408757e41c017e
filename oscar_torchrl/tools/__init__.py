"""Tools on top of the library and the app: the dataset generator and the D / D_ood picture."""
