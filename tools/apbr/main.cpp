// apbr: the command-line front end over the renderer library (synth, convert, info, render, compare).
int main() { return 0; }
