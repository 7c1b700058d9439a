"""The live view: a local web page of the floor, the particle cloud and the estimate, served while a run plays.

* ``encode``: what a page needs of the floor (the scene, once) and of each frame (a compact binary message);
* ``server``: an asyncio + websockets server in a background thread, serving the page (``static/``, shipped in the
  package, nothing fetched from the network) and fanning each frame out to every open tab;
* ``replay``: a recording stepped through the localization pipeline in real time, with pause and seek.

Nothing here is imported by the library below it; the CLI (``floorloc replay``, ``floorloc live --view``) wires it.
"""
