"""The mtcm-viz command line (typer): parse, call one library function, print."""
