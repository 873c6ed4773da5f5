"""The result folder: atomic writing (writer.py), PLY meshes (ply.py), and what a reconstruction
writes into it (write.py)."""
