"""The trained policies that ship with apricot, one teacher and one student per primitive
(README.md here says how each was trained); apricot.rl.shipped finds and checks them."""
