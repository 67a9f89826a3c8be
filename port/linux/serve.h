/* The device server (`envprobe serve`): the camera loop and the HTTP side (host, POSIX threads). */
#ifndef EP_SERVE_H
#define EP_SERVE_H
int cmd_serve(int argc, char **argv);
#endif
