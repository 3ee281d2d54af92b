"""The exceptions that mean bad input, in a module that imports nothing: the command line
names them, and refuses bad input with them, before JAX is loaded."""


class CliError(Exception):
    """Bad input on the command line: printed as one line, exit code 2."""


class SceneError(ValueError):
    """A scene file that cannot be used; the message names the file, the key and the problem."""


class SceneWarning(UserWarning):
    """Something in a scene's files that is drawn, but maybe not as meant: a material the
    mesh names and its .mtl lacks, a missing .mtl, a texture map ignored. One line each,
    naming file, line and material."""


class MeshError(ValueError):
    """A mesh file that cannot be used: missing, unreadable, empty, or not a valid polygon mesh."""


class TextureError(ValueError):
    """An image file that cannot be used as a texture map (missing, unreadable, too large);
    the message names the file, and the material file and line that named it."""


class OutputError(OSError):
    """An output that could not be written (a full disk, a file-size limit), naming it;
    nothing of it was written (the old file, if any, is kept whole)."""

    def __str__(self):
        return self.args[0] if self.args else "cannot write"
