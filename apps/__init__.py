"""Applications: the command-line programs that fly or design and record into the catalogue
(``hil-sim``, ``hil-design``). They sit above every library layer."""
