from pgjax.cli import console

console()
