<?xml version="1.0"?>
<storage>
<image_width>1280</image_width>
</storage>
