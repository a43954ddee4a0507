<?xml version="1.0"?>
<!DOCTYPE lolz [
 <!ENTITY lol "lol">
]>
<opencv_storage>
<image_width>&lol;</image_width>
</opencv_storage>
